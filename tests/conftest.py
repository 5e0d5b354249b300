"""Session fixtures shared by the test modules: the tiny scenario prepared once, the hand-worked
golden instance, the brute-force oracle and the repository's OPTW data.

The builders themselves live in ``tests/helpers.py``; test modules take them from here as
fixtures rather than importing one another.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import helpers
import pytest

from planner.problem import Instance
from planner.state import MissionState


@pytest.fixture(scope="session")
def optw_dir() -> Path:
    """The OPTW benchmark folder inside the checkout (``scenarios/optw/``)."""
    assert (helpers.OPTW / "bks.csv").is_file(), f"{helpers.OPTW}: the OPTW data is missing"
    return helpers.OPTW


@pytest.fixture(scope="session")
def tiny_prepared(tmp_path_factory):
    """``scenarios/tiny.toml`` run through the whole pipeline once per session (own cache).

    Shared by every test that asks for it: treat it as read-only.
    """
    from services.pipeline.prepare import prepare

    return prepare(helpers.TINY, cache_dir=tmp_path_factory.mktemp("tiny-cache"))


@pytest.fixture(scope="session")
def tiny_instance(tiny_prepared) -> Instance:
    """The tiny scenario's OPTWIND instance (read-only)."""
    return tiny_prepared.instance


@pytest.fixture(scope="session")
def hand_instance() -> Instance:
    """The hand-worked golden instance (optimum 2.0 by route [0, 1, 3]; see
    ``helpers.golden_instance``)."""
    return helpers.golden_instance()


@pytest.fixture(scope="session")
def build_instance() -> Callable[..., Instance]:
    """The hand-made instance builder (sites on a line, nodes listed by hand)."""
    return helpers.build_instance


@pytest.fixture(scope="session")
def brute_force() -> Callable[[Instance, MissionState | None], tuple[float, list[int]]]:
    """The oracle: ``brute_force(instance, state=None) -> (best value, a best route)``."""
    return helpers.brute_force



@pytest.fixture
def speed_target(request) -> Callable[[bool, str], None]:
    """``speed_target(met, what)``: asserts ``met`` in a test marked ``timed`` (run by
    ``make test-timed`` on a quiet machine); elsewhere only prints a missed target, so a loaded
    machine cannot fail the default suite on wall time."""
    timed = request.node.get_closest_marker("timed") is not None

    def check(met: bool, what: str) -> None:
        if timed:
            assert met, what
        elif not met:
            print(f"speed target missed (asserted only under -m timed): {what}")

    return check
