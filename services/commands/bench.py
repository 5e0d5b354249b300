"""`skylight bench ...`: benchmarks that print figures, never timed tests.

Each benchmark module adds its own sub-command through ``register_bench(subparsers)``.
"""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS = ("bench_prepare", "bench_optw", "bench_scale")


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="run a benchmark and print its figures")
    bench_sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name in BENCHMARKS:
        module = importlib.import_module(f"services.commands.{name}")
        module.register_bench(bench_sub)
