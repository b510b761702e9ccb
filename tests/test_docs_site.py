"""The documentation site builds offline with warnings as errors and has every page it promises.

Builds ``docs/`` (Sphinx, ``docs/conf.py``) into a temporary folder, in one process (``-j 1``), with
no cache from an earlier run, then checks the built site against what is found in the checkout: a page
per ``docs/*.md``, per ``notebooks/*.ipynb`` and per public module of the package (walked with pkgutil
here, independently of conf.py's own walk), and the two tutorials. ``-W`` makes every warning an error,
among them a Markdown link to a missing page or heading (``myst.xref_missing``) and a docstring that
is not valid RST.
"""

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# not API pages: the deprecated alias of smath, ``python -m`` and the command line (a command table)
EXCLUDED = {"sindyc_ev.math", "sindyc_ev.__main__", "sindyc_ev.cli"}


def public_modules(package="sindyc_ev", path=ROOT / "sindyc_ev"):
    out = []
    for info in pkgutil.iter_modules([str(path)]):
        full = f"{package}.{info.name}"
        if info.name.startswith("_") or full in EXCLUDED:
            continue
        out.append(full)
        if info.ispkg:
            out += public_modules(full, path / info.name)
    return out


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    if not (DOCS / "conf.py").is_file():
        pytest.skip("no docs/ beside the tests (an installed copy of the tests)")
    out = tmp_path_factory.mktemp("docs")
    cmd = [
        sys.executable,
        "-m",
        "sphinx",
        "-W",
        "--keep-going",
        "-q",
        "-j",
        "1",
        "-b",
        "html",
        "-d",
        str(out / "doctrees"),
        str(DOCS),
        str(out / "site"),
    ]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"sphinx-build failed ({run.returncode}):\n{run.stderr[-6000:]}"
    return out / "site"


def test_every_note_and_notebook_has_a_page(site):
    notes = sorted(p.stem for p in DOCS.glob("*.md"))
    notebooks = sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert {"control", "identification", "systems", "index", "api"} <= set(notes)
    assert len(notebooks) >= 7
    missing = [f"{n}.html" for n in notes if not (site / f"{n}.html").is_file()]
    missing += [f"notebooks/{n}.html" for n in notebooks if not (site / "notebooks" / f"{n}.html").is_file()]
    assert not missing, f"no page for {missing}"
    # a notebook is rendered with its stored outputs (figures embedded), not as bare code
    assert "<img" in (site / "notebooks" / f"{notebooks[0]}.html").read_text(encoding="utf-8")
    # Markdown cross-links between notes are resolved into links to the built pages
    assert 'href="control.html"' in (site / "systems.html").read_text(encoding="utf-8")


def test_every_public_module_has_an_api_page(site):
    modules = public_modules()
    assert {
        "sindyc_ev",
        "sindyc_ev.system",
        "sindyc_ev.identification.estimator",
        "sindyc_ev.ev",
        "sindyc_ev.ev.planner",
    } <= {"sindyc_ev", *modules}
    modules.append("sindyc_ev")
    missing = [m for m in modules if not (site / "api" / f"{m}.html").is_file()]
    assert not missing, f"no API page for {missing}"
    built = {p.stem for p in (site / "api").glob("*.html")}
    assert not {m for m in built if m == "sindyc_ev.math" or m.startswith(("sindyc_ev.cli", "sindyc_ev.__"))}


def test_the_tutorials_exist(site):
    for page, title, section in (
        ("own_system", "Your own system", "Track a reference"),
        ("real_data", "Real data", "Unmeasured states, free-run scoring and output feedback"),
    ):
        path = site / "tutorials" / f"{page}.html"
        assert path.is_file(), f"no tutorial {page}"
        text = path.read_text(encoding="utf-8")
        assert title in text and section in text
