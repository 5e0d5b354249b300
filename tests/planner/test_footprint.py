"""Tests of planner.footprint: the memory estimate and the refusal before a solve."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.footprint import (
    MemoryBudgetError,
    Sizes,
    check_fits,
    default_limit_bytes,
    estimate,
    format_bytes,
    parse_bytes,
)

TINY = Path(__file__).resolve().parents[2] / "scenarios" / "tiny.toml"

#: A real-sized pit (the issue's target rung and beyond): sizes only, nothing allocated.
BIG = Sizes(n_nodes=30_000, n_views=3_000_000, n_patches=8_000, n_sites=330, n_divisions=200)


@pytest.mark.parametrize("solver", ["greedy", "timewindow", "routing", "exact"])
def test_estimate_grows_with_views_and_nodes(solver):
    """More views or more nodes never need less memory; the parts add up to the total."""
    small = Sizes(n_nodes=1000, n_views=50_000, n_patches=2000, n_sites=50, n_divisions=50)
    more_views = Sizes(n_nodes=1000, n_views=500_000, n_patches=2000, n_sites=50, n_divisions=50)
    more_nodes = Sizes(n_nodes=5000, n_views=50_000, n_patches=2000, n_sites=50, n_divisions=50)
    a, b, c = (estimate(s, solver) for s in (small, more_views, more_nodes))
    assert a.total_bytes < b.total_bytes and a.total_bytes <= c.total_bytes
    assert a.total_bytes == sum(a.parts.values())


def test_scorer_memory_is_linear_in_views():
    """Without routing's matrices the estimate is affine in views: no pair term is left."""
    sizes = [Sizes(n_nodes=1000, n_views=v, n_patches=2000, n_sites=50, n_divisions=50)
             for v in (10**5, 2 * 10**5, 3 * 10**5)]
    t = [estimate(s, "greedy").total_bytes for s in sizes]
    assert t[2] - t[1] == t[1] - t[0] > 0


def test_routing_model_is_quadratic_in_candidates_up_to_its_cap():
    """Routing's OR-Tools matrices grow with the square of its candidates, up to the model's
    node cap (ortools_model.MAX_MODEL_NODES), and not at all past it."""
    from planner.solvers.routing.ortools_model import MAX_MODEL_NODES

    def part(m):
        s = Sizes(n_nodes=m, n_views=10, n_patches=1, n_sites=2, n_divisions=1,
                  has_division_caps=False)
        return estimate(s, "routing").parts["ortools matrices"]
    half = MAX_MODEL_NODES // 2
    assert part(half - 2) * 4 == part(2 * half - 2)  # +2: the start and end nodes
    assert part(MAX_MODEL_NODES) == part(10 * MAX_MODEL_NODES) > part(MAX_MODEL_NODES - 1)


def test_the_target_rung_fits_four_gib():
    """The issue's target, 10,000 nodes and a million views, is estimated under 4 GiB for
    routing (it was about 12 GiB with a matrix entry per pair of candidates)."""
    target = Sizes(n_nodes=10_000, n_views=1_000_000, n_patches=3_000, n_sites=250,
                   n_divisions=140)
    fp = estimate(target, "routing")
    assert fp.total_bytes < 4 * 2**30
    check_fits(fp, 4 * 2**30)


def test_a_real_sized_instance_over_the_limit_is_refused_with_size_and_knob():
    """30,000 nodes and 3 million views under a limit below the estimate: refused, saying the
    size and the knob (sizes only: nothing is allocated)."""
    fp = estimate(BIG, "routing")
    limit = 512 * 2**20
    assert fp.total_bytes > limit
    with pytest.raises(MemoryBudgetError) as err:
        check_fits(fp, limit)
    msg = str(err.value)
    assert "30,000 nodes" in msg and "3,000,000 qualifying views" in msg
    assert "--max-memory" in msg and "512.0 MiB" in msg and "spacing_m" in msg
    check_fits(fp, fp.total_bytes)  # exactly the estimate fits


@pytest.mark.parametrize("text,expected", [("4G", 4 * 2**30), ("512M", 512 * 2**20),
                                           ("1.5GiB", int(1.5 * 2**30)), ("2000", 2000),
                                           ("64k", 64 * 2**10)])
def test_parse_bytes(text, expected):
    """Sizes with binary units parse to bytes."""
    assert parse_bytes(text) == expected


@pytest.mark.parametrize("text", ["", "four", "-1G", "0", "4X"])
def test_parse_bytes_rejects_nonsense(text):
    """A size that is not a positive number with a known unit is a clear error."""
    with pytest.raises(ValueError, match="memory size"):
        parse_bytes(text)


def test_default_limit_is_a_share_of_the_machine():
    """The default is positive and below the machine's memory."""
    from planner.footprint import machine_memory_bytes

    lim = default_limit_bytes()
    assert 0 < lim <= max(machine_memory_bytes(), 4 * 2**30)
    assert format_bytes(3 * 2**30) == "3.0 GiB"


def test_negative_sizes_are_errors():
    """Counts below zero are refused when the sizes are made."""
    with pytest.raises(ValueError, match="n_views"):
        Sizes(n_nodes=1, n_views=-1, n_patches=1, n_sites=1, n_divisions=1)


def test_plan_refuses_before_solving(tmp_path, capsys):
    """`skylight plan --max-memory` below the estimate exits 2 with the size and the knob, and
    writes no plan; a bad size is refused before anything is prepared."""
    from services.commands.cli import main

    out = tmp_path / "plan.json"
    code = main(["plan", str(TINY), "--solver", "greedy", "--max-memory", "1M", "--out",
                 str(out), "--cache-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "--max-memory" in err and "qualifying views" in err
    assert "Traceback" not in err and not out.exists()
    code = main(["plan", str(TINY), "--max-memory", "lots", "--cache-dir", str(tmp_path / "c")])
    assert code == 2 and "--max-memory" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
