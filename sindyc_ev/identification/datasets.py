"""Identification datasets: separate train / validation / test trajectories, with metadata.

A dataset is a folder with ``dataset.json`` and one CSV per trajectory
(:meth:`sindyc_ev.simulation.Trajectory.to_csv` columns). ``dataset.json``
(schema ``"sindyc-ev/identification-dataset"``, version 1) holds:

``schema``, ``schema_version``
    the format;
``model``
    the system's name (a registered system, or a user's);
``system``
    how to rebuild the system: ``{"name", "source"}`` with source ``"registry"`` or
    ``"file:PATH:NAME"`` (optional: a file of an older version has none and names a
    registered model);
``params``
    the system's parameters (``EVParams.to_dict()`` for the EV models, a dict for the
    others; required — ``{}`` means the system's defaults, said explicitly);
``dt_s``
    the sample interval;
``generation``
    how the data were made (signal, seeds, sizes, noise; free-form);
``files``
    one entry per trajectory: ``{"name", "role" ("train" | "validation" | "test"),
    "file" (CSV beside dataset.json), "samples", "metadata"}``; at least one
    entry of each role.

:func:`load_dataset` checks all of it first (:func:`check_dataset_info`) and raises a
:class:`~sindyc_ev.errors.DataError` naming the missing or malformed field
(``docs/identification.md``, "dataset.json format", has every key).

The runs of :func:`generate_dataset` are the system's excitation design's
(:meth:`~sindyc_ev.signals.ExcitationDesign.dataset_runs`). The default design, for any
system without its own (every input excited within its bounds,
:func:`~sindyc_ev.signals.excite_inputs`): train runs of the signal (seeds ``seed, seed+1,
...``), validation runs of the signal (``seed+100``, ``seed+101``), test runs of the signal
(``seed+200``) and of random steps (``seed+201``), so that the test also measures another
input shape than the one trained on. The EV models' design adds the speed-following driver
and a drive cycle in the test set (:mod:`sindyc_ev.ev.excitation`).

Measurement noise (Gaussian, per state, optional) is added to train and
validation states only; test trajectories stay noise-free so that errors
are measured against the truth.

Examples
--------
>>> from sindyc_ev.identification.datasets import generate_dataset
>>> ds = generate_dataset("lotka-volterra", n_train=1, duration_s=60.0, dt_s=0.1)
>>> [name for name, _ in ds.train + ds.validation + ds.test]
['train_00_am-prbs', 'validation_signal', 'validation_signal_2', 'test_signal', 'test_steps']
"""

from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from sindyc_ev.errors import DataError, MissingFileError, UsageError
from sindyc_ev.identification.errors import IdentificationError
from sindyc_ev.io import write_json
from sindyc_ev.safe_load import read_json, snippet
from sindyc_ev.signals import check_options, excitation_design
from sindyc_ev.simulation import Trajectory

if TYPE_CHECKING:
    from sindyc_ev.system import BaseSystem

__all__ = [
    "IdentificationDataset",
    "generate_dataset",
    "make_trajectory",
    "save_dataset",
    "load_dataset",
    "check_dataset_info",
    "DATASET_SCHEMA",
    "DATASET_SIZES",
    "dataset_size",
    "MAX_N_TRAIN",
    "MAX_RUN_DURATION_S",
    "MAX_TRAIN_SAMPLES",
    "continues_record",
    "continued_record",
    "joined",
    "rejoined_training",
]

DATASET_SCHEMA = "sindyc-ev/identification-dataset"
DATASET_VERSION = 1

#: The one definition of the identification dataset sizes (``identify-data``, ``identify``,
#: ``mpc``, ``compare``, ``track``, ``campaign`` and ``run`` all use it, through
#: :func:`dataset_size`): 8 training runs of 2500 samples (20,000 samples), and a quick
#: version of a few seconds. Sizes are in samples, so that a system sampled at 0.05 s gets
#: as many samples as the EV at 1 s, not twenty times more.
DATASET_SIZES = {"full": {"n_train": 8, "n_samples": 2500}, "quick": {"n_train": 2, "n_samples": 600}}


#: Safety bounds on a simulated dataset (``identify-data`` / ``identify`` refuse more without
#: ``--no-limits``, a study's configuration without ``[limits] lift = true``): 1000 training runs
#: (125 × the standard 8), runs of at most 1e5 s (27.8 h) each, and at most 1e7 training samples in
#: all — the regression matrix of 1e7 samples of a degree-3 library over five variables is
#: already about 4.5 GB (``quick_n_train = 1e9`` was accepted and ran out of memory).
MAX_N_TRAIN = 1000
MAX_RUN_DURATION_S = 1e5
MAX_TRAIN_SAMPLES = 10_000_000


def continues_record(name: str, block: Trajectory, record_name: str, record: Trajectory, dt_s: float) -> bool:
    """Whether validation record ``name`` is the block carved from the end of training record ``record_name``:
    named ``RECORD_validation``, from the same source where both name one, and its first sample one step
    after the record's last (within half a step: timestamps of a log's epoch round at that magnitude)."""
    if name != f"{record_name}_validation":
        return False
    src_a, src_b = block.metadata.get("source"), record.metadata.get("source")
    if src_a is not None and src_b is not None and src_a != src_b:
        return False
    return abs(float(block.time_s[0]) - float(record.time_s[-1]) - dt_s) < 0.5 * dt_s


def continued_record(name: str, block: Trajectory, train, dt_s: float) -> int | None:
    """The index in ``train`` (``[(name, Trajectory), ...]``) of the record that validation record ``name``
    continues (:func:`continues_record`), or None."""
    for i, (tname, ttr) in enumerate(train):
        if continues_record(name, block, tname, ttr, dt_s):
            return i
    return None


def joined(record: Trajectory, block: Trajectory) -> Trajectory:
    """``record`` followed by the ``block`` that continues it: one trajectory."""
    return record.replace(
        time_s=np.concatenate([record.time_s, block.time_s]),
        states=np.vstack([record.states, block.states]),
        inputs=np.vstack([record.inputs, block.inputs]),
    )


def rejoined_training(dataset) -> list:
    """The whole training record: each carved validation block appended to the training record it
    continues (:func:`continued_record`), other validation records added as trajectories of their own."""
    train = list(dataset.train)
    for name, tr in dataset.validation:
        i = continued_record(name, tr, train, dataset.dt_s)
        if i is None:
            train.append((name, tr))
        else:
            train[i] = (train[i][0], joined(train[i][1], tr))
    return train


def dataset_size(quick: bool = False, dt_s: float = 1.0) -> dict:
    """``{"n_train", "duration_s"}`` of the standard (or quick) dataset sampled at ``dt_s``.

    >>> dataset_size(), dataset_size(quick=True, dt_s=0.1)
    ({'n_train': 8, 'duration_s': 2500.0}, {'n_train': 2, 'duration_s': 60.0})
    """
    size = DATASET_SIZES["quick" if quick else "full"]
    return {"n_train": size["n_train"], "duration_s": round(size["n_samples"] * float(dt_s), 12)}


@dataclass
class IdentificationDataset:
    """Train / validation / test trajectories of one system.

    Attributes
    ----------
    model_name : str
        The system's name.
    params : object
        The system's parameters (``EVParams`` for the EV models).
    dt_s : float
    train, validation, test : list of (name, Trajectory)
    metadata : dict
    system : BaseSystem or None
        The system the data came from (None if it cannot be rebuilt).
    """

    model_name: str
    params: Any  # a parameter object (with to_dict) or a mapping
    dt_s: float
    train: list = field(default_factory=list)
    validation: list = field(default_factory=list)
    test: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    system: BaseSystem | None = None

    def trajectories(self, role: str) -> list[Trajectory]:
        """Trajectories of one role (``"train"``, ``"validation"``, ``"test"``)."""
        return [t for _, t in getattr(self, role)]

    @property
    def n_samples(self) -> int:
        return sum(t.time_s.size for _, t in self.train)


def make_trajectory(time_s, states, inputs, *, model_name: str = "general", system=None) -> Trajectory:
    """Wrap arrays (in the system's state and input order) as a :class:`Trajectory`.

    ``system`` (a System object) wins over ``model_name`` (a registered system).
    """
    from sindyc_ev.systems import make_system

    model = system if system is not None else make_system(model_name)
    try:
        return Trajectory.of(model, time_s, states, inputs)
    except ValueError as exc:
        raise IdentificationError(str(exc)) from None


def _with_noise(traj: Trajectory, noise_std: dict | None, rng) -> Trajectory:
    if not noise_std:
        return traj
    x = traj.states.copy()
    for name, std in noise_std.items():
        if name not in traj.state_names:
            raise IdentificationError(f"noise given for unknown state {name!r}; states are {traj.state_names}")
        x[:, traj.state_names.index(name)] += rng.normal(0.0, float(std), x.shape[0])
    return traj.replace(states=x, metadata=dict(traj.metadata, noise_std=dict(noise_std)))


def _resolve(system, params):
    from sindyc_ev.system import BaseSystem
    from sindyc_ev.systems import make_system

    if isinstance(system, BaseSystem):
        return system if params is None else system.replace_params(params)
    return make_system(system, params)


def generate_dataset(
    model_name="general",
    *,
    signal: str = "am-prbs",
    n_train: int | None = None,
    duration_s: float | None = None,
    validation_duration_s: float | None = None,
    dt_s: float = 1.0,
    seed: int = 0,
    amplitude: float = 0.5,
    noise_std: dict | None = None,
    params=None,
    progress: bool = False,
    x0=None,
    min_dwell: int = 2,
    design=None,
    **design_options,
) -> IdentificationDataset:
    """Simulate a dataset (see the module docstring for its design).

    Parameters
    ----------
    model_name : str or System, default="general"
        A registered system's name, or a System object (e.g. a user's).
    signal : str, default="am-prbs"
        A kind of :func:`sindyc_ev.signals.excite` for the training runs.
    n_train : int, optional
        Training runs (default: the standard size, :func:`dataset_size`).
    duration_s : float, optional
        Length of each training run (default: the standard size at ``dt_s``).
    validation_duration_s : float, optional
        Length of validation and test runs (default ``duration_s / 2``).
    dt_s : float, default=1.0
    seed : int, default=0
    amplitude : float, default=0.5
    noise_std : dict, optional
        ``{state_name: std}`` measurement noise on train and validation states.
    params : optional
        The system's parameters (``EVParams`` for the EV models).
    progress : bool, default=False
        Show a progress bar over the simulated runs.
    x0 : array-like, optional
        Initial state of every run (default: the design's; a closed-loop design's equilibrium).
    min_dwell : int, default=2
        Hold time of the PRBS / step signals, in samples.
    design : ExcitationDesign, optional
        The excitation design (default: the system's, :func:`~sindyc_ev.signals.excitation_design`;
        :class:`~sindyc_ev.stabilised_excitation.ClosedLoopExcitation` for closed-loop data).
    **design_options
        Options of the system's excitation design (its ``dataset_options``; the EV models':
        ``test_cycle``, ``cycle_dither``, ``mix_driving``, ``cooling``, see
        :meth:`sindyc_ev.ev.excitation.VehicleExcitation.dataset_runs`); an option the design
        does not take is a ``UsageError``.

    Returns
    -------
    IdentificationDataset
    """
    if not 0 < amplitude <= 1:
        raise UsageError(f"amplitude must be in (0, 1], got {amplitude!r}")
    model = _resolve(model_name, params)
    params = model.params
    size = dataset_size(False, dt_s)
    n_train = size["n_train"] if n_train is None else n_train
    duration_s = size["duration_s"] if duration_s is None else duration_s
    rng = np.random.default_rng(seed + 999)
    vdur = duration_s / 2 if validation_duration_s is None else validation_duration_s
    pdict = model.params_dict()
    design = excitation_design(model) if design is None else design
    check_options(design, design_options, "dataset", model)
    plan, design_meta = design.dataset_runs(
        model, signal, n_train=n_train, seed=seed, duration_s=duration_s, validation_duration_s=vdur, **design_options
    )
    out: dict[str, list] = {"train": [], "validation": [], "test": []}
    for name, role, kind, s, dur, kw in tqdm(
        plan, desc="identification data", unit="run", disable=not progress, leave=False
    ):
        traj = design.excite(
            model,
            kind,
            duration_s=dur,
            dt_s=dt_s,
            seed=s,
            x0=x0,
            amplitude=amplitude,
            min_dwell=min_dwell,
            substeps=10,
            **kw,
        )
        traj = traj.replace(metadata=dict(traj.metadata, params=pdict))
        if role != "test":
            traj = _with_noise(traj, noise_std, rng)
        out[role].append((name, traj))
    meta = {
        "model": model.name,
        "signal": signal,
        "seed": int(seed),
        "dt_s": float(dt_s),
        "n_train": int(n_train),
        "duration_s": float(duration_s),
        "validation_duration_s": float(vdur),
        "amplitude": float(amplitude),
        "noise_std": noise_std,
        "min_dwell": int(min_dwell),
        **design_meta,
    }
    shares = [
        t.metadata["excitation"]["closed_loop"]["saturation_share"]
        for role in out.values()
        for _, t in role
        if "closed_loop" in t.metadata.get("excitation", {})
    ]
    if shares and isinstance(meta.get("closed_loop"), dict):
        meta["closed_loop"] = dict(meta["closed_loop"], saturation_share_max=float(max(shares)))
    return IdentificationDataset(
        model.name, params, float(dt_s), out["train"], out["validation"], out["test"], meta, model
    )


def save_dataset(dataset: IdentificationDataset, folder: str | Path) -> Path:
    """Write ``dataset.json`` and one CSV per trajectory into ``folder``."""
    from sindyc_ev.systems import system_source

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for role in ("train", "validation", "test"):
        for name, tr in getattr(dataset, role):
            tr.to_csv(folder / f"{name}.csv")
            meta = {k: v for k, v in tr.metadata.items() if k != "params"}
            files.append(
                {"name": name, "role": role, "file": f"{name}.csv", "samples": int(tr.time_s.size), "metadata": meta}
            )
    params = dataset.params.to_dict() if hasattr(dataset.params, "to_dict") else dict(dataset.params or {})
    source = system_source(dataset.system) if dataset.system is not None else None
    write_json(
        folder / "dataset.json",
        {
            "schema": DATASET_SCHEMA,
            "schema_version": DATASET_VERSION,
            "model": dataset.model_name,
            "system": None if source is None else {"name": source["name"], "source": source["source"]},
            "params": params,
            "dt_s": dataset.dt_s,
            "generation": dataset.metadata,
            "files": files,
        },
    )
    return folder


#: Keys every ``dataset.json`` needs, with what each holds (the messages of :func:`check_dataset_info`).
_REQUIRED = {
    "schema": f"the string {DATASET_SCHEMA!r}",
    "schema_version": f"the integer {DATASET_VERSION}",
    "model": 'the system\'s name, e.g. "general"',
    "dt_s": "the sample interval in s, a number > 0",
    "params": "the system's parameters (EVParams.to_dict() for the EV models, a dict of numbers "
    "for the others; a run folder's params.toml shows them)",
    "files": 'a list of {"name", "role", "file"} entries, one per trajectory CSV',
}
_ROLES = ("train", "validation", "test")


def check_dataset_info(info, path: Path) -> None:
    """Raise :class:`~sindyc_ev.errors.DataError` naming the first problem of a ``dataset.json``
    (read as ``info``, beside its CSV files): every key of the format, its type, every
    ``files`` entry, their files, and at least one trajectory of each role."""
    where = f"{path}: "
    doc = '; the format is in docs/identification.md ("dataset.json format")'
    if not isinstance(info, dict):
        raise DataError(where + "expected a JSON object" + doc)
    missing = [k for k in _REQUIRED if k not in info]
    if missing:
        raise DataError(where + "missing " + "; ".join(f"{k!r} ({_REQUIRED[k]})" for k in missing) + doc)
    if info["schema"] != DATASET_SCHEMA or info["schema_version"] != DATASET_VERSION:
        raise DataError(
            where + f"not a version-{DATASET_VERSION} {DATASET_SCHEMA} file (schema "
            f"{info['schema']!r}, schema_version {info['schema_version']!r})" + doc
        )
    if not isinstance(info["model"], str) or not info["model"].strip():
        raise DataError(where + f"'model' must be {_REQUIRED['model']}, got {snippet(info['model'])}")
    dt = info["dt_s"]
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
        raise DataError(where + f"'dt_s' must be {_REQUIRED['dt_s']}, got {snippet(dt)}")
    if not isinstance(info["params"], dict):
        raise DataError(where + f"'params' must be an object: {_REQUIRED['params']}; got {snippet(info['params'])}")
    for key, kind in (("system", dict), ("generation", dict)):
        if info.get(key) is not None and not isinstance(info[key], kind):
            raise DataError(where + f"{key!r} must be an object (or left out), got {snippet(info[key])}")
    files = info["files"]
    if not isinstance(files, list) or not files:
        raise DataError(where + f"'files' must be a non-empty list: {_REQUIRED['files']}" + doc)
    names = set()
    for k, f in enumerate(files):
        if not isinstance(f, dict):
            raise DataError(where + f'files[{k}] must be an object {{"name", "role", "file"}}, got {snippet(f)}')
        bad = [key for key in ("name", "role", "file") if not isinstance(f.get(key), str) or not f[key]]
        if bad:
            raise DataError(
                where + f"files[{k}] needs {', '.join(repr(b) for b in bad)} (strings: the "
                "trajectory's name, its role train|validation|test, its CSV file beside "
                f"dataset.json); got {snippet(f)}"
            )
        if f["role"] not in _ROLES:
            raise DataError(
                where
                + f"files[{k}] ({snippet(f['name'])}) has role {snippet(f['role'])}; roles are "
                + ", ".join(_ROLES)
            )
        if f["name"] in names:
            raise DataError(where + f"files[{k}]: the name {snippet(f['name'])} is used twice")
        names.add(f["name"])
        if f.get("metadata") is not None and not isinstance(f["metadata"], dict):
            raise DataError(where + f"files[{k}] ({snippet(f['name'])}): 'metadata' must be an object")
        if not os.path.isfile(path.parent / f["file"]):
            raise MissingFileError(
                where + f"files[{k}] ({snippet(f['name'])}) names {snippet(f['file'])}, which is "
                f"not a file in {path.parent}"
            )
    roles = {f["role"] for f in files}
    empty = [r for r in _ROLES if r not in roles]
    if empty:
        raise DataError(
            where + f"no trajectory with role {' or '.join(repr(r) for r in empty)}; identify "
            "fits on 'train', selects the threshold on 'validation' and reports on 'test', so "
            "each needs at least one entry in 'files'"
        )


def _dataset_system(info: dict, path: Path, system=None):
    """The system of a dataset: the one given, the file it names, or the registered model."""
    from sindyc_ev.errors import ParameterError
    from sindyc_ev.systems import rebuild_system

    params = info.get("params")
    if system is not None:
        if system.name != info["model"]:
            raise IdentificationError(f"{path}: the data are of {info['model']!r}, the system given is {system.name!r}")
        try:
            return system.replace_params(params) if params else system
        except ParameterError as exc:
            raise DataError(f"{path}: 'params': {exc}") from None
    try:
        system = rebuild_system(
            {"name": info["model"], "source": (info.get("system") or {}).get("source"), "params": params}
        )
    except ParameterError as exc:
        raise DataError(f"{path}: 'params': {exc}") from None
    if system is None:
        from sindyc_ev.systems import file_source

        spec = file_source(info.get("system") or {})
        where = (
            f" (the dataset says it was defined in {spec}; a data file never runs code, so name it "
            f"yourself: --system {spec})"
            if spec
            else ""
        )
        raise IdentificationError(
            f"{path}: system {info['model']!r} is not registered; name its file with --system FILE.py:NAME{where}"
        )
    return system


def _check_folder(folder: Path) -> None:
    """Refuse a dataset "folder" that is a file, does not exist or cannot be reached."""
    try:
        st = folder.stat()
    except FileNotFoundError:
        raise MissingFileError(
            f"{folder}: no such dataset folder; create a dataset with `sindyc-ev identify-data --out DIR`"
        ) from None
    except OSError as exc:
        raise DataError(
            f"{folder}: this dataset folder cannot be reached ({exc.strerror or exc}); check the "
            "permissions of its folders"
        ) from None
    if not stat.S_ISDIR(st.st_mode):
        raise MissingFileError(
            f"{folder} is a file, not a dataset folder; give the folder that holds "
            "dataset.json (written by `sindyc-ev identify-data --out DIR`)"
        )


def load_dataset(folder: str | Path, system=None) -> IdentificationDataset:
    """Read a dataset written by :func:`save_dataset` (format in the module docstring).

    Parameters
    ----------
    folder : path-like
    system : BaseSystem, optional
        The system the data are of, for a user's system whose file moved.
    """
    folder = Path(folder)
    path = folder / "dataset.json"
    _check_folder(folder)
    try:
        path.stat()
    except FileNotFoundError:
        raise MissingFileError(f"{path} not found; create a dataset with `sindyc-ev identify-data --out DIR`") from None
    except OSError:
        pass  # read_json says why it cannot be read
    info = read_json(path, "dataset file")
    check_dataset_info(info, path)
    model = _dataset_system(info, path, system)
    ds = IdentificationDataset(
        model.name, model.params, float(info["dt_s"]), metadata=info.get("generation") or {}, system=model
    )
    pdict = model.params_dict()
    for f in info["files"]:
        tr = Trajectory.from_csv(folder / f["file"], model)
        tr = tr.replace(metadata=dict(f.get("metadata") or {}, params=pdict, source=str(folder / f["file"])))
        getattr(ds, f["role"]).append((f["name"], tr))
    return ds
