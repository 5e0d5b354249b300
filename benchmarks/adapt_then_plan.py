"""Does tuning the match rule to a pit's first images make a better plan? The whole loop.

For each pit (generated from its seed with ``skylight generate``, or a scenario file):

1. **first images**: ``skylight model PIT --objective optwind --solvers greedy`` (the smallest
   plan of Table 1, a stand-in for a mission's first sol of images), rendered and
   reconstructed; its COLMAP database holds the pairs it verified;
2. ``skylight calibrate FIRST --adapt``: the repository's match rule with its intercept moved
   to those pairs;
3. **adapted** and **file**: ``skylight model PIT --objective model --solvers routing`` with the
   adapted parameters and with the repository's, side by side in the same run.

Prints one line per pit and plan (images, predicted and reconstructed achievable coverage,
models built) and writes them to ``OUT/adapt.json``. Nothing is fitted to these pits but the
one intercept, from the first plan's loop alone.

    .venv/bin/python benchmarks/adapt_then_plan.py --seeds 100-105 --out out/adapt-held-out
    .venv/bin/python benchmarks/adapt_then_plan.py --scenario scenarios/mars_skylight.toml \\
        --out out/adapt-mars
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path

SKYLIGHT = [sys.executable, "-m", "services.commands.cli"]


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def _run(argv: list[str], log: Path) -> None:
    with log.open("a") as fh:
        fh.write("$ " + " ".join(argv) + "\n")
        fh.flush()
        subprocess.run(argv, check=True, stdout=fh, stderr=subprocess.STDOUT)


def _row(folder: Path) -> dict:
    table = json.loads((folder / "table1.json").read_text())
    return table["rows"][0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=None, help="generated pits, e.g. 100-105")
    ap.add_argument("--scenario", type=Path, action="append", default=[])
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "commands.log"
    pits: list[Path] = []
    if args.seeds:
        gen = args.out / "pits"
        for seed in _seeds(args.seeds):
            _run([*SKYLIGHT, "generate", "--seed", str(seed), "--out", str(gen)], log)
        pits += sorted(gen.glob("gen*.toml"))
    pits += args.scenario
    results = []
    for pit in pits:
        name = pit.stem
        base = args.out / name
        first = base / "first"
        common = ["--references", "none", "--time-limit", str(args.time_limit)]
        if not (first / "table1.json").exists():  # a loop done is not run again
            _run([*SKYLIGHT, "model", str(pit), "--objective", "optwind", "--solvers",
                  "greedy", *common, "--out", str(first)], log)
        params = base / "adapted.toml"
        _run([*SKYLIGHT, "calibrate", str(first), "--adapt", "--out", str(params)], log)
        for label, extra in (("adapted", ["--recon-params", str(params)]), ("file", [])):
            if not (base / label / "table1.json").exists():
                _run([*SKYLIGHT, "model", str(pit), "--objective", "model", "--solvers",
                      "routing", *common, *extra, "--out", str(base / label)], log)
        fit = tomllib.loads(params.read_text())["fit"]
        for label in ("first", "adapted", "file"):
            r = _row(base / label)
            row = {"pit": name, "plan": label, "images": r["images"],
                   "predicted_pct": r.get("model_predicted_pct"),
                   "reconstructed_pct": r["coverage_achievable_pct"],
                   "wall_pct": r["wall_coverage_pct"], "models": r["models"],
                   "intercept_shift": fit["intercept_shift"]}
            results.append(row)
            pred = row["predicted_pct"]
            print(f"{name:<16} {label:<8} shift {row['intercept_shift']:+.2f}  images "
                  f"{row['images']:>4}  predicted "
                  f"{'-' if pred is None else format(pred, '.1f'):>5}  reconstructed "
                  f"{row['reconstructed_pct']:5.1f}  whole wall {row['wall_pct']:5.1f}  "
                  f"models {row['models']}", flush=True)
        (args.out / "adapt.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
