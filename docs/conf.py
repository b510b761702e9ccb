"""Sphinx configuration of the sindyc-ev documentation site.

Build (offline, warnings are errors)::

    sphinx-build -W --keep-going -b html docs site      # or: make docs

Sources:

* ``docs/*.md``: the method notes, MyST Markdown (parsed by myst-nb, which includes myst-parser);
* ``docs/tutorials/*.md``: prose tutorials (code blocks are shown, not executed);
* ``notebooks/*.ipynb``: rendered by myst-nb from their **stored outputs** (``nb_execution_mode = "off"``);
  see ``_sync_notebooks`` for how they enter the source tree;
* ``docs/api.md``: ``sphinx.ext.autosummary`` walks the package recursively (nothing hand-kept), one page
  per public module under ``docs/api/`` (generated at build time, not committed), numpydoc docstrings.

What the build checks: every warning fails it (``-W``), among them a Markdown link to a page or heading
that does not exist (``myst.xref_missing``: ``myst_all_links_external = False``, heading anchors up to
level 3), a document that is in no toctree, an ``autodoc`` import failure and docstring RST errors.
It does not check external URLs (no network) nor, outside the Markdown pages, unresolved Python
cross-references in docstrings (``nitpicky`` is off: numpydoc type strings such as ``array_like`` or
``(n, m) ndarray`` are not objects).
"""

from __future__ import annotations

import filecmp
import os
import pkgutil
import re
import shutil
import sys
import tempfile
import weakref
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent

# document the package of this checkout, whatever else is installed
sys.path.insert(0, str(ROOT))

import sindyc_ev  # noqa: E402

project = "sindyc-ev"
author = "the sindyc-ev authors"
copyright = "the sindyc-ev authors, MIT licence"
release = sindyc_ev.__version__
version = release

# and numpydoc, set up in ``setup`` below through its own hook
extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

# -- notebooks ------------------------------------------------------------------------------------
# The notebooks live in ``notebooks/`` (where the tests execute them), outside this source directory,
# and Sphinx reads documents from the source directory only. Rather than moving the source directory
# to the repository root (every other file would then need an exclude pattern) or committing symlinks
# (lost on some checkouts and in archives), each build mirrors ``notebooks/*.ipynb`` into
# ``docs/notebooks/`` (git-ignored, like autosummary's ``docs/api/``): a notebook is copied only when it
# differs (so incremental builds stay incremental), atomically (a concurrent build never reads half a
# file), and a mirrored notebook whose original is gone is removed. ``notebooks/`` stays the only copy
# anyone edits.
NOTEBOOKS_SRC = ROOT / "notebooks"
NOTEBOOKS_DST = DOCS / "notebooks"


def _sync_notebooks(src: Path = NOTEBOOKS_SRC, dst: Path = NOTEBOOKS_DST) -> list[str]:
    dst.mkdir(exist_ok=True)
    names = sorted(p.name for p in src.glob("*.ipynb"))
    for name in names:
        target = dst / name
        if target.exists() and filecmp.cmp(src / name, target, shallow=False):
            continue
        fd, tmp = tempfile.mkstemp(dir=dst, prefix=".sync-", suffix=".tmp")
        os.close(fd)
        shutil.copy2(src / name, tmp)
        os.replace(tmp, target)
    for stale in dst.glob("*.ipynb"):
        if stale.name not in names:
            stale.unlink(missing_ok=True)
    return names


NOTEBOOKS = _sync_notebooks()

nb_execution_mode = "off"  # render the stored outputs; never run a kernel
nb_merge_streams = True

# -- Markdown ----------------------------------------------------------------------------------------
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3  # [text](identification.md#your-own-logs) resolves to the heading
myst_all_links_external = False  # relative links are cross-references: a missing target is a warning

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**/.ipynb_checkpoints", "**/.sync-*"]
templates_path = ["_templates"]

# -- API -----------------------------------------------------------------------------------------------
autosummary_generate = True
autosummary_ignore_module_all = False  # a module's page lists its ``__all__`` (the names it offers)
autosummary_imported_members = False
# modules left out of the API pages (the recursive walk finds everything else by itself):
# the deprecated alias of ``smath``, ``python -m`` and the command line (documented as commands).
API_EXCLUDED = ("sindyc_ev.math", "sindyc_ev.__main__", "sindyc_ev.cli")


def public_modules(package: str = "sindyc_ev", path: Path = ROOT / "sindyc_ev", excluded=API_EXCLUDED) -> list[str]:
    """Every public module of ``package``, read from the source tree (nothing imported): a name with no
    component starting with ``_``, not in ``excluded`` nor below an excluded package."""
    found = []
    for _, name, ispkg in pkgutil.iter_modules([str(path)]):
        full = f"{package}.{name}"
        if name.startswith("_") or full in excluded:
            continue
        found.append(full)
        if ispkg:
            found += public_modules(full, path / name, excluded)
    return sorted(found)


# The module template (``_templates/autosummary/module.rst``) lists, on each package's page, the modules
# of this list whose parent it is; autosummary's ``:recursive:`` then generates their pages in turn.
# (Autosummary's own ``modules`` variable holds only the submodules a package names in its ``__all__``.)
autosummary_context = {"api_modules": public_modules()}
# autosummary writes the pages into ``docs/api/`` and never removes one: a page left from a module that
# was renamed or removed would fail the build (its import fails), so the stale ones go first.
for _stale in (DOCS / "api").glob("*.rst"):
    if _stale.stem not in autosummary_context["api_modules"]:
        _stale.unlink(missing_ok=True)
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"  # numpydoc's Parameters sections say the types
autoclass_content = "class"
add_module_names = False

numpydoc_show_class_members = False  # members are documented by autodoc, not listed twice
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()

# -- HTML ------------------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"sindyc-ev {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "navbar_align": "left",
}
html_static_path: list[str] = []
html_copy_source = False


# -- docstrings: configuration, not edits of the package ---------------------------------------------------
def _reexports(modules: list[str]) -> dict[str, str]:
    """``{"module.name": "home.qualname"}`` for each class and function a module offers in its ``__all__``
    but which is defined (and documented) in another public module: the module's page links to that
    documentation instead of repeating it (one description per object, no duplicate targets)."""
    import importlib
    import inspect

    public = set(modules)
    out = {}
    for name in modules:
        module = importlib.import_module(name)
        for member in getattr(module, "__all__", ()):
            obj = getattr(module, member, None)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            home, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", "")
            if home == name or home not in public or "." in qualname:
                continue
            home_all = getattr(importlib.import_module(home), "__all__", None)
            if (qualname in home_all) if home_all is not None else not qualname.startswith("_"):
                out[f"{name}.{member}"] = f"{home}.{qualname}"
    return out


autosummary_context["api_reexports"] = _reexports(autosummary_context["api_modules"])

_LITERAL = re.compile(r"(``.*?``|`[^`]*`)")


# a literal or a role glued to a word: ``Parameter``s
_GLUED = re.compile(r"(``[^`]+``|(?<![`\w])`[^`]+`(?!`))(?=\w)")


def _plain_text_markup(app, what, name, obj, options, lines):
    """Two plain-text habits of the docstrings that RST reads otherwise, fixed on the way in:
    ``|v|``, ``|defect|`` (absolute values, which RST would read as substitution references; the
    package uses none) are escaped outside literals and roles; a literal glued to a word
    (a plural written as a literal plus "s", an error in RST) gets an escaped space, which renders
    as nothing."""
    for i, line in enumerate(lines):
        line = _GLUED.sub(r"\1\\ ", line)
        if "|" in line and not line.lstrip().startswith("|"):
            line = "".join(part if part.startswith("`") else part.replace("|", r"\|") for part in _LITERAL.split(line))
        lines[i] = line


def _skip_sklearn_machinery(app, what, name, obj, skip, options):
    """scikit-learn adds ``set_fit_request`` & co. to every estimator; their docstrings point into
    scikit-learn's own documentation."""
    if name == "get_metadata_routing" or re.fullmatch(r"set_\w+_request", name):
        return True
    return None


#: numpydoc's docstring template, compiled once per builder (see ``_numpydoc_object``)
_NUMPYDOC_TEMPLATES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _numpydoc_object(obj, what=None, doc=None, config=None, builder=None):
    """numpydoc's ``get_doc_object`` with its Jinja template compiled once per build: numpydoc compiles
    it afresh for every call (a new Jinja environment each time), for every docstring and every signature.
    Passed to numpydoc through its own hook (``numpydoc.setup(app, get_doc_object_=...)``); the pages are the
    same byte for byte. Without a builder (numpydoc's signature check) the template is numpydoc's plain one,
    kept under this function as its key."""
    from numpydoc import docscrape, docscrape_sphinx

    config = {} if config is None else config
    key = _numpydoc_object if builder is None else builder
    template = _NUMPYDOC_TEMPLATES.get(key)
    if template is None:  # the first call: numpydoc's own, which compiles the template
        found = docscrape_sphinx.get_doc_object(obj, what=what, doc=doc, config=config, builder=builder)
        _NUMPYDOC_TEMPLATES[key] = config["template"]
        return found
    config["template"] = template
    return docscrape.get_doc_object(
        obj,
        what=what,
        doc=doc,
        config=config,
        class_doc=docscrape_sphinx.SphinxClassDoc,
        func_doc=docscrape_sphinx.SphinxFunctionDoc,
        obj_doc=docscrape_sphinx.SphinxObjDoc,
    )


def setup(app):
    from numpydoc import numpydoc

    numpydoc.setup(app, get_doc_object_=_numpydoc_object)  # the extension, with the template compiled once
    app.connect("autodoc-process-docstring", _plain_text_markup)
    app.connect("autodoc-skip-member", _skip_sklearn_machinery)
