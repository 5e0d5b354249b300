"""Tests of running campaigns (services.campaign.driver and engines): failure rows, resume
after a SIGKILL of the driver, and the same table from the local pool and from Ray."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import helpers
import pytest

from services.campaign import (
    LocalEngine,
    comparable,
    load_campaign,
    read_table,
    run_campaign,
)
from services.pipeline.errors import UserError

# a start after the end (each value alone is fine with the base scenario, whose span moves
# with its start): those points fail, the others run
GRID = f'''schema_version = 1
name = "small"
scenario = "{helpers.TINY}"
run = "plan"
[settings]
solver = "greedy"
[[axis]]
path = "mission.start_utc"
values = [2025-06-01T00:00:00Z, 2025-06-09T00:00:00Z]
[[axis]]
path = "mission.end_utc"
values = [2025-06-08T00:00:00Z, 2025-06-10T00:00:00Z]
[[axis]]
path = "thresholds.view_h_deg.rel_deg[1]"
values = [40.0, 60.0]
'''


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("campaign") / "small.toml"
    p.write_text(GRID)
    return p


@pytest.fixture(scope="module")
def local_run(campaign_file, tmp_path_factory):
    """The campaign through the local pool once (shared by the tests below)."""
    out = tmp_path_factory.mktemp("local")
    result = run_campaign(load_campaign(campaign_file), out,
                          LocalEngine(workers=2, cache_dir=str(out / "cache")))
    return out, result


def test_failure_rows_do_not_stop_the_campaign(local_run):
    """The point that breaks a rule is a failure row with its error; the others ran."""
    out, result = local_run
    t = read_table(out / "results.parquet")
    assert result.total == 8 and result.failed == 2 and result.done == 6
    bad = [i for i, s in enumerate(t["status"]) if s == "failed"]
    assert [(t["mission.start_utc"][i], t["mission.end_utc"][i]) for i in bad] == \
        [("2025-06-09T00:00:00Z", "2025-06-08T00:00:00Z")] * 2
    for i in bad:
        assert "mission: expected end_utc after start_utc" in t["error"][i]
        assert t["model_value_pct"][i] is None
    ok = [i for i, s in enumerate(t["status"]) if s == "ok"]
    assert all(t["model_value_pct"][i] > 0 and t["error"][i] == "" for i in ok)
    assert t["point"] == list(range(8))
    for rid in t["run_id"]:
        assert (out / "runs" / rid / "result.json").is_file()
    assert all((out / "runs" / t["run_id"][i] / "plan.json").is_file() for i in ok)
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 9 and csv_lines[0].startswith("point,run_id,status,error,")


def test_a_folder_with_finished_runs_needs_resume(local_run, campaign_file):
    """Without --resume a used folder is refused; with it nothing is run again."""
    out, _ = local_run
    engine = LocalEngine(workers=1)
    with pytest.raises(UserError, match="--resume"):
        run_campaign(load_campaign(campaign_file), out, engine)
    again = run_campaign(load_campaign(campaign_file), out, engine, resume=True)
    assert (again.skipped, again.done, again.failed) == (8, 0, 0)


def test_ray_gives_the_same_table(local_run, campaign_file, tmp_path):
    """The same campaign on Ray (started here: 2 CPUs, no dashboard) gives the same table."""
    ray = pytest.importorskip("ray")
    from services.campaign import RayEngine

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    try:
        result = run_campaign(load_campaign(campaign_file), tmp_path,
                              RayEngine(workers=2, cache_dir=str(tmp_path / "cache")))
    finally:
        ray.shutdown()
    assert (result.done, result.failed) == (6, 2)
    local = comparable(read_table(local_run[0] / "results.parquet"))
    assert comparable(read_table(tmp_path / "results.parquet")) == local


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.commands.cli", "campaign", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(helpers.ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_resume_after_sigkill_gives_the_uninterrupted_table(tmp_path):
    """SIGKILL the driver half way, resume: the table equals an uninterrupted run's, and no
    run is done twice."""
    body = GRID.replace('values = [40.0, 60.0]', 'values = [30.0, 40.0, 50.0, 60.0]')
    cf = tmp_path / "c.toml"
    cf.write_text(body)
    full, cut = tmp_path / "full", tmp_path / "cut"
    subprocess.run(_cli(str(cf), "--out", str(full), "--workers", "1", "--quiet"),
                   env=_env(), check=False, capture_output=True, timeout=240)
    total = len(read_table(full / "results.parquet")["run_id"])
    assert total == 16
    p = subprocess.Popen(_cli(str(cf), "--out", str(cut), "--workers", "1", "--quiet"),
                         env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and len(list(cut.glob("runs/*/result.json"))) < 4:
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    before = {f.parent.name: f.stat().st_mtime_ns for f in cut.glob("runs/*/result.json")}
    assert 4 <= len(before) < total, "the kill did not land half way"
    r = subprocess.run(_cli(str(cf), "--out", str(cut), "--workers", "1", "--resume"),
                       env=_env(), capture_output=True, text=True, timeout=240)
    assert f"{len(before)} finished before, {total - len(before)} done now" in r.stdout \
        or f"{len(before)} finished before, " in r.stdout, r.stdout + r.stderr
    # a finished run was never redone: its result file is the one written before the kill
    for rid, mtime in before.items():
        assert (cut / "runs" / rid / "result.json").stat().st_mtime_ns == mtime
    assert len(list(cut.glob("runs/*/result.json"))) == total
    assert comparable(read_table(cut / "results.parquet")) == \
        comparable(read_table(full / "results.parquet"))
    meta = json.loads((cut / "campaign.json").read_text())
    assert meta["run_ids"] == read_table(cut / "results.parquet")["run_id"]


# slow: it starts a real Ray head (45 s alone, up to 4 min beside the other test worker), and
# the head's client server answers a loaded 2-core machine late or not at all (two fresh-clone
# CI runs of 2026-12-24 failed on it, "Starting Ray client server failed" and "ray client
# connection timeout"); `make test-all` runs it; the retry of an aborted connection is tested without Ray
# (test_a_cluster_connection_the_head_aborts_is_tried_again)
@pytest.mark.slow
def test_a_cluster_through_the_ray_client_gives_the_same_table(local_run, campaign_file,
                                                                tmp_path):
    """A Ray head started apart (`ray start --head`, as on a cluster) reached through the Ray
    Client (`--address ray://HOST:PORT`, the `cluster` extra) runs the campaign with the
    driver's code uploaded, and gives the local pool's table."""
    pytest.importorskip("ray.util.client")
    import socket

    from services.campaign import RayEngine

    def free_port() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    import shutil
    import tempfile

    ray_exe = str(Path(sys.executable).parent / "ray")

    def start_head() -> tuple[subprocess.Popen, int, str] | None:
        """One `ray start --head`, or None when it exits before its client server listens:
        Ray gives its raylet a fixed 30 s to register, which a loaded 2-core machine can miss."""
        gcs, client = free_port(), free_port()
        # Ray's unix sockets live under --temp-dir: a pytest tmp_path is too long for them
        ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
        # the loopback address: Ray would otherwise pick the address of the default route
        head = subprocess.Popen([ray_exe, "start", "--head", "--block", f"--port={gcs}",
                                 f"--ray-client-server-port={client}", "--num-cpus=2",
                                 "--node-ip-address=127.0.0.1", "--include-dashboard=false",
                                 "--disable-usage-stats", f"--temp-dir={ray_tmp}"],
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                # the client server a connection starts gets 30 s to answer by
                                # default, which a loaded 2-core machine can miss
                                env={**os.environ,
                                     "RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S": "180"})
        deadline = time.monotonic() + 120
        while True:  # the client server takes a while to listen
            try:
                socket.create_connection(("127.0.0.1", client), timeout=1).close()
                return head, client, ray_tmp
            except OSError:
                if head.poll() is not None:
                    try:  # what it started before giving up (a GCS server) goes with it
                        os.killpg(head.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    shutil.rmtree(ray_tmp, ignore_errors=True)
                    return None
                assert time.monotonic() < deadline, "no Ray client server within 120 s"
                time.sleep(0.5)

    log = (tmp_path / "head.log").open("w")
    started = None
    for _attempt in range(3):
        started = start_head()
        if started is not None:
            break
    assert started is not None, (
        "ray start --head failed 3 times: " + (tmp_path / "head.log").read_text()[-2000:])
    head, client, ray_tmp = started
    try:
        out = tmp_path / "out"
        result = run_campaign(load_campaign(campaign_file), out,
                              RayEngine(workers=2, address=f"ray://127.0.0.1:{client}",
                                        cache_dir=str(tmp_path / "cache")))
    finally:
        if head.poll() is None:  # --block: its SIGTERM stops every Ray process it started
            os.killpg(head.pid, signal.SIGTERM)
            head.wait(timeout=60)
        log.close()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert (result.done, result.failed) == (6, 2)
    local = comparable(read_table(local_run[0] / "results.parquet"))
    assert comparable(read_table(out / "results.parquet")) == local


def test_a_cluster_connection_the_head_aborts_is_tried_again():
    """The Ray Client's "Starting Ray client server failed" (ConnectionAbortedError) is tried
    again, up to CLIENT_CONNECT_TRIES times, each after a shutdown; anything else is not."""
    from services.campaign import engines

    class FakeRay:
        def __init__(self, fails: int, error: type[Exception] = ConnectionAbortedError):
            self.fails, self.error, self.inits, self.shutdowns = fails, error, 0, 0

        def init(self, **kw):
            self.inits += 1
            assert kw["address"] == "ray://h:1" and kw["runtime_env"] == {"py_modules": ["m"]}
            if self.inits <= self.fails:
                raise self.error("Starting Ray client server failed")

        def shutdown(self):
            self.shutdowns += 1

    ok = FakeRay(fails=engines.CLIENT_CONNECT_TRIES - 1)
    engines._connect_client(ok, "ray://h:1", ["m"])
    assert (ok.inits, ok.shutdowns) == (engines.CLIENT_CONNECT_TRIES,
                                        engines.CLIENT_CONNECT_TRIES - 1)
    never = FakeRay(fails=99)
    with pytest.raises(ConnectionAbortedError):
        engines._connect_client(never, "ray://h:1", ["m"])
    assert never.inits == engines.CLIENT_CONNECT_TRIES
    other = FakeRay(fails=99, error=ConnectionRefusedError)
    with pytest.raises(ConnectionRefusedError):
        engines._connect_client(other, "ray://h:1", ["m"])
    assert other.inits == 1
