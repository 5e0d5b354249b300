"""What mutual TLS and access control cost: the scheduler's flood test, open and over TLS.

Usage (from the repository root)::

    .venv/bin/python benchmarks/flood_tls.py [--reports 2000] [--rounds 2]

Each round runs ``skylight scheduler --synthetic 1`` twice, both times as a client of a router
in this process with the rover's session a client too (the flood of
``tests/services/onboard/test_scheduler_service.py::test_flood_of_image_reports``): once on plain TCP with no
access control, once over mutual TLS with the access rules of ``services.onboard.bus`` (``--tls-dir``,
the rover's own certificate publishing), alternating which goes first. It sends
the same number of image reports as fast as the bus takes them and times until every one is
acknowledged, then prints reports per second per run and the median of each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from planner.synthetic import random_instance  # noqa: E402
from schemas import messages as m  # noqa: E402
from services.onboard.bus import (  # noqa: E402
    BusSettings,
    Outbox,
    RoverKeys,
    TlsFiles,
    free_tcp_endpoint,
    publish_json,
    query_json,
)
from services.onboard.certs import make_certs  # noqa: E402

KEYS = RoverKeys("r1")


def _reports(inst, n):
    out = []
    for i in range(n):
        node = i % inst.n_nodes
        sl = inst.views_of(node)
        patches = [m.PatchResult(patch=int(k), accepted=True,
                                 ratings_deg=dict(zip(inst.rating_names, map(float, r),
                                                      strict=True)))
                   for k, r in zip(inst.view_patch[sl], inst.view_ratings_deg[sl], strict=True)]
        out.append(dict(image_id=f"flood-{i}", t_s=float(inst.node_open_s[node]),
                        site=inst.site_names[int(inst.node_site[node])], pan_deg=0.0,
                        tilt_deg=-5.0, patches=patches))
    return out


def run(tls: bool, n: int, work: Path, certs: Path) -> float:
    """Reports per second until all ``n`` are acknowledged."""
    journal = work / f"j-{'tls' if tls else 'open'}-{time.monotonic_ns()}.sqlite"
    ep = free_tcp_endpoint()
    router = None
    if tls:
        ep = ep.replace("tcp/", "tls/")
        router = zenoh.open(BusSettings(mode="router", listen=(ep,), acl_rovers=("r1",),
                                        tls=TlsFiles.from_dir(certs, "router")).to_config())
        rover_bus = BusSettings(mode="client", connect=(ep,), tls=TlsFiles.from_dir(certs, "r1"))
        extra = ["--tls-dir", str(certs), "--connect", ep]
    else:  # the same topology: a router here, the rover and the scheduler its clients
        router = zenoh.open(BusSettings(mode="router", listen=(ep,)).to_config())
        rover_bus = BusSettings(mode="client", connect=(ep,))
        extra = ["--mode", "client", "--connect", ep]
    session = zenoh.open(rover_bus.to_config())
    acked: set[int] = set()
    lock = threading.Lock()

    def on_ack(sample):
        seqs = json.loads(sample.payload.to_bytes())["seqs"].get("r1", [])
        with lock:
            acked.update(seqs)
    sub = session.declare_subscriber(KEYS.ack, on_ack)
    log = open(work / "scheduler.log", "ab")
    proc = subprocess.Popen([sys.executable, "-m", "services.commands.cli", "scheduler", "--synthetic",
                             "1", "--journal", str(journal), "--reoptimise-time", "0.5",
                             "--quiet", *extra], stdout=log, stderr=subprocess.STDOUT,
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        t0 = time.monotonic()
        while not query_json(session, KEYS.plan_latest, 0.3):
            if proc.poll() is not None or time.monotonic() - t0 > 60:
                raise RuntimeError(f"scheduler did not start ({proc.returncode})")
            time.sleep(0.05)
        rover = Outbox(session, "r1")
        msgs = [rover.make(m.ImageReport, **f) for f in _reports(random_instance(1), n)]
        payloads = [m.encode(x) for x in msgs]
        seqs = {x.seq for x in msgs}
        t0 = time.monotonic()
        for p in payloads:
            publish_json(session, p, key=KEYS.image)
        while True:
            with lock:
                if seqs <= acked:
                    break
            if time.monotonic() - t0 > 120:
                raise RuntimeError("not every report was acknowledged in 120 s")
            time.sleep(0.002)
        return n / (time.monotonic() - t0)
    finally:
        proc.send_signal(2)
        proc.wait(30)
        sub.undeclare()
        session.close()
        if router is not None:
            router.close()
        log.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reports", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="flood-tls-"))
    certs = work / "certs"
    make_certs(certs, ("r1",))
    got: dict[bool, list[float]] = {False: [], True: []}
    for i in range(args.rounds):
        for tls in ((False, True) if i % 2 == 0 else (True, False)):
            rate = run(tls, args.reports, work, certs)
            got[tls].append(rate)
            print(f"round {i + 1} {'TLS + access control' if tls else 'open':>20}: "
                  f"{rate:8.0f} reports/s", flush=True)
    o, t = statistics.median(got[False]), statistics.median(got[True])
    print(f"median: open {o:.0f}/s, TLS + access control {t:.0f}/s ({t / o:.2f}x)")


if __name__ == "__main__":
    main()
