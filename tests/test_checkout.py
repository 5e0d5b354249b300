"""The checkout stands alone: nothing reads outside it, and test modules do not import each other."""

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: What the tests and the commands run, and what people read: code, tests, scripts, the build
#: and CI files, the README and the docs.
CHECKED = sorted({*ROOT.glob("planner/**/*.py"), *ROOT.glob("schemas/**/*.py"),
                  *ROOT.glob("services/**/*.py"), *ROOT.glob("ground/**/*.py"),
                  *ROOT.glob("tests/**/*.py"), *ROOT.glob("benchmarks/*.py"),
                  *ROOT.glob("docs/**/*.md"), ROOT / "README.md", ROOT / "mkdocs.yml",
                  ROOT / "Makefile", ROOT / ".ci" / "run", ROOT / "pyproject.toml",
                  ROOT / "compose.yaml", ROOT / "Dockerfile"})
#: Spelled in pieces so that this file does not match itself.
OUTSIDE = ("/" + "work/", "../" + "shared", "shared/" + "benchmarks", "/" + "home/")


@pytest.mark.parametrize("path", CHECKED, ids=[str(p.relative_to(ROOT)) for p in CHECKED])
def test_no_path_outside_the_checkout(path):
    """No source, test, script or build file names a folder outside the repository."""
    text = path.read_text()
    for needle in OUTSIDE:
        assert needle not in text, f"{path.relative_to(ROOT)} names {needle!r}"


def test_test_modules_do_not_import_each_other():
    """Shared test code is in helpers.py and conftest.py, never in another test module."""
    modules = {p.stem for p in (ROOT / "tests").rglob("test_*.py")}
    for path in (ROOT / "tests").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert name.split(".")[0] not in modules | {"tests"}, (path.name, name)


def test_timed_and_slow_are_registered_and_out_of_the_default_run():
    """Both markers are declared, and the default options deselect both."""
    opts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    declared = {m.split(":")[0] for m in opts["markers"]}
    assert {"slow", "timed"} <= declared
    assert "-m 'not slow and not timed'" in opts["addopts"]


def test_test_modules_mirror_the_packages():
    """Every test module but the repository-wide ones lives in the folder of the package it
    tests (``tests/planner/team/`` for ``planner/team/``), and test file names are unique."""
    repo_wide = {"test_architecture", "test_checkout", "test_compose", "test_docs",
                 "test_install"}
    seen: dict[str, Path] = {}
    for path in (ROOT / "tests").rglob("test_*.py"):
        assert path.stem not in seen, f"{path} and {seen[path.stem]} share a name"
        seen[path.stem] = path
        folder = path.parent.relative_to(ROOT / "tests")
        if folder == Path("."):
            assert path.stem in repo_wide, f"{path.name} belongs in the folder of its package"
        else:
            assert (ROOT / folder / "__init__.py").is_file(), \
                f"tests/{folder} mirrors no package (no {folder}/__init__.py)"
