"""Solver parameters from TOML (planner.solvers.params) and ``--params`` on the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner.solvers import SolverParams, get_solver
from planner.solvers.routing import RoutingParams, RoutingSolver
from planner.synthetic import random_instance

TINY = Path(__file__).resolve().parents[3] / "scenarios" / "tiny.toml"
DETERMINISTIC = "[routing]\nortools_solution_limit = 30\nils_iterations = 60\n"


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "params.toml"
    path.write_text(text)
    return path


def test_tables_become_checked_dataclasses(tmp_path):
    """Each table sets its solver's fields; the rest keep their defaults; arrays are tuples."""
    p = SolverParams.from_file(_write(tmp_path, DETERMINISTIC + "powers = [1, 2]\n"
                                      "[exact]\nnum_workers = 2\n[repair]\nmax_candidates = 5\n"))
    assert p.of("routing") == RoutingParams(ortools_solution_limit=30, ils_iterations=60,
                                            powers=(1.0, 2.0))
    assert p.of("exact").num_workers == 2 and p.of("exact").max_arcs == 40_000
    assert p.of("repair").max_candidates == 5
    assert p.of("greedy") == type(p.of("greedy"))()
    solver = get_solver("routing", p)
    assert isinstance(solver, RoutingSolver) and solver.params.ils_iterations == 60


def test_deterministic_mode_from_a_file_repeats(tmp_path):
    """The counted routing mode loaded from TOML gives the same plan twice."""
    p = SolverParams.from_file(_write(tmp_path, DETERMINISTIC))
    inst = random_instance(3, n_sites=6, n_patches=12, speed_m_per_s=0.03,
                           max_total_distance_m=160.0, max_distance_per_division_m=90.0)
    a = get_solver("routing", p).solve(inst, time_limit_s=30.0, seed=1)
    b = get_solver("routing", p).solve(inst, time_limit_s=30.0, seed=1)
    assert a.visits == b.visits and a.info["ils_iterations"] == 60


@pytest.mark.parametrize("text, needle", [
    ("[routing]\nils_iteration = 5\n", "[routing]: unknown key 'ils_iteration'"),
    ("[routing]\nils_iterations = -5\n", "[routing]: ils_iterations must be >= 0"),
    ("[routing]\nnoise = 'x'\n", "[routing] noise: expected float"),
    ("[routing]\nils_iterations = 2.5\n", "[routing] ils_iterations: expected int"),
    ("[routing]\nreplace = 1\n", "[routing] replace: expected bool"),
    ("[routing]\npowers = ['a']\n", "[routing] powers[0]: expected float"),
    ("[rooting]\n", "unknown table [rooting]"),
    ("routing = 3\n", "routing must be a table"),
    ("[routing\n", "not valid TOML"),
])
def test_bad_files_name_the_file_and_key(tmp_path, text, needle):
    """Every mistake is one ValueError naming the file and the table/key."""
    path = _write(tmp_path, text)
    with pytest.raises(ValueError) as err:
        SolverParams.from_file(path)
    assert str(path) in str(err.value) and needle in str(err.value)


def test_cli_plan_and_compare_take_params(tmp_path, capsys):
    """``skylight plan --params`` and ``compare --params`` use the file; a bad one is one
    error line naming it, exit code 2."""
    from services.commands.cli import main

    good = _write(tmp_path, DETERMINISTIC)
    args = ["--time-limit", "20", "--cache-dir", str(tmp_path / "c"), "--params", str(good)]
    assert main(["plan", str(TINY), "--json", *args]) == 0
    first = json.loads(capsys.readouterr().out)
    assert main(["plan", str(TINY), "--json", *args]) == 0
    assert json.loads(capsys.readouterr().out)["value"] == first["value"]
    assert main(["compare", str(TINY), "--solvers", "greedy", "routing", "--json", *args]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["solver"] for r in rows] == ["greedy", "routing"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[routing]\nnoise = 2.0\n")
    assert main(["plan", str(TINY), "--cache-dir", str(tmp_path / "c"), "--params",
                 str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "noise" in err


def test_the_shipped_deterministic_file_is_routing_by_counts():
    """scenarios/params/deterministic.toml loads and stops routing by counts, not the clock."""
    from helpers import SCENARIOS

    p = SolverParams.from_file(SCENARIOS / "params" / "deterministic.toml")
    routing = p.of("routing")
    assert routing.ortools_solution_limit == 30 and routing.ils_iterations == 400


def test_replace_tries_left_out_is_the_objectives_and_given_is_kept():
    """A file that leaves ``replace_tries`` out leaves it to the objective (None); one that
    gives it keeps it, 0 (every visit) included."""
    from planner.solvers.routing import RoutingParams

    assert SolverParams.from_dict({"routing": {}}).of("routing").replace_tries is None
    for tries in (0, 3):
        got = SolverParams.from_dict({"routing": {"replace_tries": tries}}).of("routing")
        assert got.replace_tries == tries
        assert got.for_objective("model").replace_tries == tries
    assert RoutingParams().for_objective("model").replace_tries == 3
    assert RoutingParams().for_objective("optwind").replace_tries == 0
    with pytest.raises(ValueError, match="replace_tries: expected int"):
        SolverParams.from_dict({"routing": {"replace_tries": 2.5}})
