"""Tests of the deployment files: compose.yaml validates and is wired as documented."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "compose.yaml"


def _compose_cli() -> list[str] | None:
    """``docker compose`` (v2 plugin) or ``docker-compose``, whichever works here."""
    if shutil.which("docker"):
        probe = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
        if probe.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return None


def _config(env: dict[str, str] | None = None, profiles: tuple[str, ...] = ()) -> str:
    cli = _compose_cli()
    if cli is None:
        pytest.skip("neither `docker compose` nor `docker-compose` is installed")
    flags = [f for p in profiles for f in ("--profile", p)]
    done = subprocess.run([*cli, "-f", str(COMPOSE), *flags, "config"], capture_output=True,
                          text=True, timeout=60, cwd=REPO, env={**os.environ, **(env or {})})
    assert done.returncode == 0, done.stderr
    return done.stdout


def _services(out: str) -> dict:
    """The services of a ``config`` output that run without a profile (compose v1 lists the
    profiled ones too; v2 leaves them out)."""
    yaml = pytest.importorskip("yaml")
    return {name: s for name, s in yaml.safe_load(out)["services"].items()
            if not s.get("profiles")}


def test_compose_config_accepts_the_file():
    """`docker compose config` accepts compose.yaml and keeps the four services."""
    out = _config()
    assert set(_services(out)) == {"router", "scheduler", "rover", "ground"}
    assert "image: eclipse/zenoh:" in out


def test_services_wait_for_healthy_dependencies():
    """Every project service waits for a healthy dependency; all four have health checks."""
    services = _services(_config())
    waits = [d for s in services.values() for d in s.get("depends_on", {}).values()]
    assert len(waits) == 3 and all(d["condition"] == "service_healthy" for d in waits)
    assert all("healthcheck" in s for s in services.values())


def test_campaign_profile_adds_a_ray_head_and_worker():
    """Profile `campaign` adds a Ray head and a worker (the skylight image, health-checked,
    the worker joining the head once it is healthy); without it neither runs."""
    yaml = pytest.importorskip("yaml")
    out = _config(profiles=("campaign",))
    services = yaml.safe_load(out)["services"]
    head, worker = services["ray-head"], services["ray-worker"]
    for s in (head, worker):
        assert s["profiles"] == ["campaign"] and s["image"] == "skylight:latest"
        assert s["entrypoint"] == ["ray"] and "--block" in s["command"]
        assert "healthcheck" in s
    assert "--head" in head["command"] and "--port=6379" in head["command"]
    assert "--address=ray-head:6379" in worker["command"]
    assert worker["depends_on"]["ray-head"]["condition"] == "service_healthy"
    assert "ray-head" not in _services(_config())


def test_router_endpoints_come_from_the_environment():
    """ZENOH_LISTEN / ZENOH_CONNECT / ZENOH_ROUTER_ENDPOINT reach the router and the services."""
    out = _config({"ZENOH_LISTEN": '["tcp/0.0.0.0:7999"]',
                   "ZENOH_CONNECT": '["tcp/ground.example:7447"]',
                   "ZENOH_ROUTER_ENDPOINT": "tcp/router:7999"})
    assert 'listen/endpoints:["tcp/0.0.0.0:7999"]' in out
    assert 'connect/endpoints:["tcp/ground.example:7447"]' in out
    assert out.count("--connect=tcp/router:7999") == 3


def test_recorder_saves_to_a_volume():
    """The ground recorder writes its .rrd into the named recordings volume."""
    text = COMPOSE.read_text()
    assert "--save=/recordings/live.rrd" in text
    assert "recordings:/recordings" in text


def test_dockerfile_installs_the_project_and_runs_skylight():
    """The image installs this project with the locked versions (uv.lock), not editable, and its
    entry point is the skylight command."""
    text = (REPO / "Dockerfile").read_text()
    assert "uv.lock" in text and "--frozen" in text and 'ENTRYPOINT ["skylight"]' in text
    assert "install -e" not in text
    ignored = (REPO / ".dockerignore").read_text().split()
    assert ".venv" in ignored and ".git" in ignored


def test_every_link_is_mutual_tls_with_access_rules():
    """The router reads the zenohd.json5 of `skylight certs` (TLS and access rules) and every
    project service connects over tls with its certificates mounted; no tcp endpoint is left."""
    text = COMPOSE.read_text()
    assert "--config=/certs/zenohd.json5" in text
    assert text.count("--tls-dir=/certs") == 3
    assert "tcp/" not in text  # no plain endpoint anywhere


def test_zenohd_config_of_skylight_certs_has_tls_and_deny_by_default(tmp_path):
    """`skylight certs` writes a router configuration with mutual TLS and deny-by-default rules."""
    import json

    from services.commands.cli import main

    assert main(["certs", "--out", str(tmp_path / "c"), "--rover", "r1"]) == 0
    conf = json.loads((tmp_path / "c" / "router" / "zenohd.json5").read_text())
    tls = conf["transport"]["link"]["tls"]
    assert conf["transport"]["link"]["rx"]["max_message_size"] < 2_000_000  # not Zenoh's 1 GiB
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"] == "/certs/ca.pem"
    acl = conf["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == {"router", "ground", "mission", "r1",
                                                  "scheduler-r1"}
