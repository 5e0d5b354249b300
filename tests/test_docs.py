"""The docs are in the repository and hold together: the site builds with no warning and no
network, the code's citations land on real pages and equations, the README is a front page."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: Where code, tests, scripts and data may cite the docs from.
SOURCES = sorted({*ROOT.glob("planner/**/*.py"), *ROOT.glob("schemas/**/*.py"),
                  *ROOT.glob("services/**/*.py"), *ROOT.glob("ground/**/*.py"),
                  *ROOT.glob("scenarios/**/*.py"), *ROOT.glob("scenarios/**/*.toml"),
                  *ROOT.glob("tests/**/*.py"), *ROOT.glob("benchmarks/*.py"),
                  ROOT / "pyproject.toml", ROOT / "compose.yaml", ROOT / "Dockerfile",
                  ROOT / "Makefile", ROOT / ".ci" / "run"})
#: An equation citation: ``eq. 4``, ``eqs. 6-7, 13``, ``eqs. 8, 10-12`` (numbers and ranges).
EQ_CITATION = re.compile(r"\beqs?\.\s*(\d+(?:\s*(?:-|,|and)\s*\d+)*)")


def _numbers(spec: str) -> set[int]:
    out: set[int] = set()
    for part in re.split(r"\s*(?:,|and)\s*", spec):
        lo, _, hi = part.partition("-")
        out.update(range(int(lo), int(hi or lo) + 1))
    return out


def test_the_site_builds_strictly_and_offline(tmp_path):
    """``mkdocs build --strict`` succeeds with no warning (broken links and anchors, pages left
    out of the navigation are warnings in mkdocs.yml), with every proxy pointed at a closed
    port so that a build that reached for the network would fail."""
    site = tmp_path / "site"
    dead = "http://127.0.0.1:9"
    env = {**os.environ, "HTTP_PROXY": dead, "HTTPS_PROXY": dead, "ALL_PROXY": dead,
           "http_proxy": dead, "https_proxy": dead, "NO_PROXY": "", "no_proxy": ""}
    result = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                             "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(site)],
                            cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log
    assert "WARNING" not in log, log
    for page in ("index.html", "architecture/index.html", "formulation/index.html",
                 "operations/index.html", "development/index.html",
                 "results/index.html", "guide/scenarios/index.html"):
        assert (site / page).is_file(), f"{page} was not built"
    assert (site / "img" / "lacus_mortis_plan_map.png").is_file()


def test_every_equation_the_code_cites_is_on_the_formulation_page():
    """Each equation number cited in code, tests or data (``eq. 11``, ``eqs. 2-13``) has its
    heading (``### Eq. 11: ...``) on ``docs/formulation.md``."""
    page = (DOCS / "formulation.md").read_text()
    defined = {int(n) for n in re.findall(r"^### Eq\. (\d+):", page, flags=re.M)}
    assert defined, "docs/formulation.md defines no equation heading"
    cited: dict[int, str] = {}
    for path in SOURCES:
        for spec in EQ_CITATION.findall(path.read_text()):
            for n in _numbers(spec):
                cited.setdefault(n, str(path.relative_to(ROOT)))
    assert cited, "no equation citation found: the pattern is broken"
    missing = {n: where for n, where in cited.items() if n not in defined}
    assert not missing, f"cited but not on docs/formulation.md: {missing}"


def test_every_docs_page_the_code_cites_exists():
    """``docs/<page>.md`` (and ``docs/results/...`` files) named in code, tests and data exist."""
    cited = 0
    for path in SOURCES:
        for ref in re.findall(r"\bdocs/[\w./-]*\w", path.read_text()):
            cited += 1
            assert (ROOT / ref).exists(), f"{path.relative_to(ROOT)} cites {ref}, which is missing"
    assert cited, "no docs citation found: the pattern is broken"


def test_nothing_cites_the_design_notes_outside_the_repository():
    """The design and the formulation are docs pages now; no source names the old notes."""
    needles = ("DESIGN" + ".md", "DESIGN" + "'s", "DESIGN" + " table", "notes/" + "optwind",
               "notes/" + "pits", "notes/" + "ephemeris")
    for path in [*SOURCES, ROOT / "README.md", *DOCS.rglob("*.md")]:
        text = path.read_text()
        for needle in needles:
            assert needle not in text, f"{path.relative_to(ROOT)} cites {needle!r}"


def test_the_readme_is_a_front_page():
    """At most 200 lines, the two commands first, one picture that exists and is small, and
    every relative link resolving to a file of the checkout."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200, f"README.md has {len(text.splitlines())} lines"
    first = re.search(r"```\n(.*?)```", text, flags=re.S)
    assert first is not None, "README.md has no command block"
    commands = [line.split("#")[0].strip() for line in first.group(1).splitlines()]
    assert commands[:2] == ["make demo", "make test"], commands
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(pictures) == 1, pictures
    picture = ROOT / pictures[0]
    assert picture.is_file() and picture.stat().st_size < 100_000, picture
    links = [t for t in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
             if not re.match(r"[a-z]+:", t)]
    assert any(t.startswith("docs/") for t in links), "README.md links nowhere into docs/"
    for target in links:
        assert (ROOT / target).exists(), f"README.md links to {target}, which is missing"


@pytest.mark.parametrize("spec, numbers", [("4", {4}), ("6-7, 13", {6, 7, 13}),
                                           ("8, 10-12", {8, 10, 11, 12}), ("2-13", set(range(2, 14)))])
def test_equation_citations_are_read_as_written(spec, numbers):
    """The citation parser expands ranges and lists."""
    assert _numbers(spec) == numbers
