"""Fuzzing the loaders of user files (issue 14): the cycle CSV loader and the surrogate JSON loader.

Every generated input either loads or raises :class:`~sindyc_ev.errors.SindycEvError` — never
another exception (a traceback for the user), and never a numpy ``RuntimeWarning`` (the test
configuration turns those into errors).
"""

from __future__ import annotations

import copy
import json
import math
import uuid
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sindyc_ev.errors import SindycEvError
from sindyc_ev.ev.cycles import DriveCycle, load_cycle
from sindyc_ev.identification.export import load_surrogate, surrogate_from_dict

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _write(folder, data: bytes | str, suffix: str):
    path = folder / f"{uuid.uuid4().hex}{suffix}"
    if isinstance(data, str):
        path.write_text(data, encoding="utf-8")
    else:
        path.write_bytes(data)
    return path


# -- cycle CSVs -----------------------------------------------------------------------------------
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**6), 10**6), st.floats(0, 60), st.floats(0, 10**4)
)
cells = st.one_of(
    numbers.map(repr),
    numbers.map(str),
    st.text(max_size=8),
    st.just(""),
    st.sampled_from(["nan", "inf", "-inf", "1e308", "-0", "0x10", "1,5", " 3 "]),
)
headers = st.one_of(
    st.sampled_from(
        [
            ["t_s", "speed_mps"],
            ["t_s", "speed_kmh"],
            ["speed_mph", "t_s"],
            ["t_s", "speed_mps", "x"],
            ["t_ms", "speed_mps"],
            ["t_s", "speed_mps", "speed_kmh"],
            ["T_S ", " Speed_MPS"],
            [],
        ]
    ),
    st.lists(st.text(max_size=10), max_size=4),
)


@st.composite
def cycle_texts(draw):
    """A CSV: a header and rows of random cells, or a plausible trace with a few cells broken."""
    header = draw(headers)
    if draw(st.booleans()):
        n = draw(st.integers(0, 40))
        dt = draw(st.sampled_from([0.1, 0.5, 1.0, 2.0, 15.0, 1000.0]))
        speeds = draw(st.lists(st.floats(0, 60), min_size=n, max_size=n))
        rows = [[repr(i * dt), repr(v)] for i, v in enumerate(speeds)]
        for _ in range(draw(st.integers(0, 3))):
            if rows:
                rows[draw(st.integers(0, len(rows) - 1))][draw(st.integers(0, 1))] = draw(cells)
    else:
        rows = draw(st.lists(st.lists(cells, max_size=4), max_size=20))
    sep = draw(st.sampled_from([",", ";", "\t"]))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    return eol.join(sep.join(r) for r in [header] + rows) + eol


def _load_cycle_or_error(path, resample):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # coarse traces and resampling are said as warnings
        try:
            cycle = load_cycle(path, resample=resample)
        except SindycEvError:
            return None
    assert isinstance(cycle, DriveCycle)
    assert np.all(np.isfinite(cycle.time_s)) and np.all(cycle.speed_mps >= 0) and len(cycle) >= 3
    assert np.all(np.isfinite(cycle.distance_m))
    return cycle


@SETTINGS
@given(text=cycle_texts(), resample=st.booleans())
def test_cycle_csv_loads_or_raises_the_projects_error(folder, text, resample):
    _load_cycle_or_error(_write(folder, text, ".csv"), resample)


@SETTINGS
@given(data=st.binary(max_size=200), resample=st.booleans())
def test_cycle_bytes_load_or_raise_the_projects_error(folder, data, resample):
    _load_cycle_or_error(_write(folder, b"t_s,speed_mps\n" + data, ".csv"), resample)


# -- surrogate JSON -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def good():
    """A valid surrogate dict of each kind, fitted once on the shipped small dataset."""
    from sindyc_ev.ev.data import small_dataset_path
    from sindyc_ev.identification import SINDyCEstimator, load_dataset
    from sindyc_ev.identification.export import surrogate_to_dict

    ds = load_dataset(small_dataset_path())
    out = {}
    for kind in ("continuous", "discrete"):
        est = SINDyCEstimator(library="linear", kind=kind, thresholds=(0.0,)).fit(
            ds.trajectories("train"), validation=ds.trajectories("validation")
        )
        out[kind] = surrogate_to_dict(est.surrogate_)
    return out


json_values = st.recursive(
    st.one_of(
        st.none(), st.booleans(), st.integers(-(10**20), 10**20), st.floats(allow_nan=True), st.text(max_size=10)
    ),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)


def _paths(node, prefix=()):
    """Every path to a value inside ``node`` (objects and lists), the shallow ones first."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list) and len(node) <= 6:
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


def _mutate(data, path, how, value, factor):
    """Apply one mutation at ``path``: delete it, replace it, scale a number, drop or repeat a list item."""
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    old = parent[key]
    if how == "delete":
        del parent[key]
    elif how == "replace":
        parent[key] = value
    elif how == "scale" and isinstance(old, (int, float)) and not isinstance(old, bool):
        parent[key] = old * factor
    elif how == "shorten" and isinstance(old, list) and old:
        parent[key] = old[:-1]
    elif how == "lengthen" and isinstance(old, list) and old:
        parent[key] = old + old[-1:]
    elif how == "nan" and isinstance(old, (int, float, list)):
        parent[key] = float("nan") if not isinstance(old, list) else [float("nan")] * len(old)


#: One mutation: a top-level field (uniformly: each is as likely as the big ``params`` table), a path
#: inside it, what to do, a replacement value and a scale factor.
mutations = st.lists(
    st.tuples(
        st.integers(0, 10**6),
        st.integers(0, 10**6),
        st.sampled_from(["delete", "replace", "scale", "shorten", "lengthen", "nan"]),
        json_values,
        st.sampled_from([0.0, -1.0, 1e-300, 1e300, math.inf, 2.5]),
    ),
    min_size=1,
    max_size=3,
)


def _mutated(good, kind, changes):
    data = copy.deepcopy(good[kind])
    for top, pick, how, value, factor in changes:
        if not isinstance(data, dict) or not data:
            break
        key = sorted(data)[top % len(data)]
        paths = [(key,)] + [(key,) + p for p in _paths(data[key])]
        _mutate(data, paths[pick % len(paths)], how, value, factor)
    return data


@SETTINGS
@given(kind=st.sampled_from(["continuous", "discrete"]), changes=mutations)
def test_surrogate_dict_loads_or_raises_the_projects_error(good, kind, changes):
    data = _mutated(good, kind, changes)
    try:
        sur = surrogate_from_dict(data, "fuzzed")
    except SindycEvError:
        return
    x, u = np.asarray(sur.x0, dtype=float), np.zeros(sur.n_inputs)
    assert np.all(np.isfinite(sur.rhs(x, u)))


@SETTINGS
@given(
    kind=st.sampled_from(["continuous", "discrete"]),
    changes=mutations,
    cut=st.integers(0, 10**6),
    junk=st.text(max_size=5),
    corrupt=st.booleans(),
)
def test_surrogate_file_loads_or_raises_the_projects_error(folder, good, kind, changes, cut, junk, corrupt):
    text = json.dumps(_mutated(good, kind, changes))
    if corrupt:  # a file cut short or with stray characters
        at = cut % (len(text) + 1)
        text = text[:at] + junk + text[at + len(junk) * 3 :]
    try:
        load_surrogate(_write(folder, text, ".json"))
    except SindycEvError:
        pass


def test_unmutated_surrogates_load(good):
    for data in good.values():
        sur = surrogate_from_dict(copy.deepcopy(data))
        assert np.all(np.isfinite(sur.rhs(np.asarray(sur.x0), np.zeros(sur.n_inputs))))
