"""The layering of docs/architecture.md holds: planner is pure, schemas stand alone, ground
skips services, services keep their layers."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_hold():
    """import-linter's contracts in pyproject.toml are kept (a forbidden import fails this)."""
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("lint-imports is not installed; install the dev extra")
    result = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_planner_sources_name_no_forbidden_module():
    """A plain-text second guard: no planner module even mentions importing the wire layers."""
    forbidden = ("import zenoh", "import rerun", "import pydantic", "from pydantic",
                 "from schemas", "import schemas", "from services", "from ground")
    for path in (ROOT / "planner").rglob("*.py"):
        text = path.read_text()
        for needle in forbidden:
            assert needle not in text, f"{path.relative_to(ROOT)} contains {needle!r}"


def test_zenoh_keys_are_spelled_only_in_the_bus():
    """No module but ``services.onboard.bus`` builds a key of the bus from a string literal."""
    import re

    literal = re.compile(r"""f?["']skylight/(?!<)""")  # skylight/<rover>/... in help text is prose
    bus = ROOT / "services" / "onboard" / "bus.py"
    for top in ("planner", "schemas", "services", "ground"):
        for path in (ROOT / top).rglob("*.py"):
            if path == bus:
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                assert not literal.search(line), f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
