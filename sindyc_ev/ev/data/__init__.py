"""Data shipped inside the package, read with :mod:`importlib.resources`.

* ``cycles/`` — the regulatory drive cycles (FTP-75, UDDS, HWFET, US06, WLTC 3b) as
  1-Hz CSVs, with FASTSim's licence (``LICENSE-fastsim``);
* ``epa/22-tstcar-ev.csv`` — EPA's 2022 charge-depleting EV dynamometer tests;
* ``identification/general_small/`` — a small identification dataset (tests, notebooks).

The provenance, the scripts that made these files and their checksums are in the source
tree's ``datasets/`` folder (``datasets/PROVENANCE.md``, ``datasets/epa/PROVENANCE.md``,
``datasets/identification/README.md``); the files here are what a wheel installs, so
every install — not only an editable one — finds them.

Examples
--------
>>> from sindyc_ev.ev.data import data_path, small_dataset_path
>>> data_path("cycles", "ftp75.csv").name
'ftp75.csv'
>>> (small_dataset_path() / "dataset.json").is_file()
True
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from sindyc_ev.errors import MissingFileError

__all__ = ["data_path", "small_dataset_path", "SMALL_DATASET"]

#: Folder name of the small identification dataset under ``identification/``.
SMALL_DATASET = "general_small"


def data_path(*parts: str) -> Path:
    """The file system path of a shipped data file or folder (``data_path("cycles", "udds.csv")``).

    Raises :class:`~sindyc_ev.errors.MissingFileError` when it is not there (a broken
    install: reinstall the package) or when the package is not on a file system (a zip
    import, which this project does not support).
    """
    node = resources.files(__name__).joinpath(*parts)
    if not isinstance(node, Path):
        raise MissingFileError(
            f"sindyc_ev's data ({'/'.join(parts)}) must be installed as files; the "
            "package is imported from an archive — install it with pip instead"
        )
    if not node.exists():
        raise MissingFileError(
            f"shipped data file {node} is missing: the installation is incomplete; "
            "reinstall sindyc-ev (pip install --force-reinstall sindyc-ev)"
        )
    return node


def small_dataset_path() -> Path:
    """The folder of the small identification dataset (``load_dataset(small_dataset_path())``)."""
    return data_path("identification", SMALL_DATASET)
