"""A hostile local process against a running mission (run as a script by the attack tests).

``python hostile_client.py ENDPOINT INSTANCE.npz SECONDS OUT.json [--squat]`` keeps trying,
for SECONDS, to join the mission's bus at ENDPOINT without certificates (a Zenoh client to
the endpoint as given and over plain TCP to the same port). Once in, until SIGTERM, it
publishes a plan claiming ``scheduler-r1`` with version 10^6 and no visits, and whenever the
scheduler's liveliness token goes (an outage) a burst of such plans and of acks claiming
``scheduler-r1`` of every report seq it has overheard; with ``--squat`` it holds the
scheduler's liveliness token itself. What it managed is written to OUT.json.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

FORGED_VERSION = 10**6
#: Forged plans and acks sent in each scheduler outage (the token gone).
BURST = 10


def _open(endpoint: str):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def main(argv: list[str]) -> int:
    import zenoh

    from planner.plan import Plan
    from planner.problem import load_instance
    from schemas import messages as m
    from services.pipeline.plan_io import plan_to_wire

    endpoint, npz, seconds, out = argv[0], Path(argv[1]), float(argv[2]), Path(argv[3])
    squat = "--squat" in argv
    stopped: list[int] = []  # SIGTERM ends the attack; the account is written all the same
    signal.signal(signal.SIGTERM, lambda signum, _frame: stopped.append(signum))
    inst = load_instance(npz)
    port = endpoint.rsplit(":", 1)[1]
    tries = [endpoint, f"tcp/127.0.0.1:{port}"]
    done = {"opened": False, "refused": [], "forged_plans": 0, "forged_acks": 0,
            "squatted": False, "seqs_overheard": 0}
    seen: set[int] = set()
    deadline = time.monotonic() + seconds
    session = None
    while session is None and time.monotonic() < deadline and not stopped:
        for ep in tries:
            try:
                session = _open(ep)
                done["opened"] = ep
                break
            except zenoh.ZError as exc:
                done["refused"].append(f"{ep}: {exc}"[:200])
        if session is None:
            time.sleep(0.5)
    if session is not None:
        for kind in ("image", "state"):
            session.declare_subscriber(f"skylight/r1/{kind}", lambda s: seen.add(
                json.loads(s.payload.to_bytes())["seq"]))
        outage: list[bool] = []  # True while the scheduler's token is gone
        session.liveliness().declare_subscriber(
            "skylight/r1/status", lambda s: outage.append(s.kind == zenoh.SampleKind.DELETE),
            history=True)
        token = session.liveliness().declare_token("skylight/r1/status") if squat else None
        done["squatted"] = token is not None
        plan = plan_to_wire(inst, Plan(visits=()), version=FORGED_VERSION,
                            based_on_state_seq=None, sender="scheduler-r1", seq=m.wall_us(),
                            made_at_s=0.0).model_dump()

        def strike() -> None:
            plan["seq"] = m.wall_us()
            session.put("skylight/r1/plan", json.dumps(plan, default=str))
            done["forged_plans"] += 1
            if seen:
                ack = m.Ack(sender="scheduler-r1", seq=m.wall_us(),
                            highest_seq={"r1": max(seen)}, seqs={"r1": sorted(seen)})
                session.put("skylight/r1/ack", ack.model_dump_json())
                done["forged_acks"] += 1
        time.sleep(1.0)
        strike()  # a plan jump while the scheduler is up
        struck_outages = 0
        while time.monotonic() < deadline and not stopped:
            if outage and outage[-1] and struck_outages < outage.count(True):
                struck_outages += 1  # the scheduler is down: a burst of forged acks and plans
                for _ in range(BURST):
                    strike()
                    time.sleep(0.05)
            time.sleep(0.02)
        done["seqs_overheard"] = len(seen)
        done["outages_seen"] = outage.count(True)
        session.close()
    out.write_text(json.dumps(done))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
