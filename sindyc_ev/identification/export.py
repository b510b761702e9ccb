"""Save and load surrogates as JSON (no pysindy needed to load).

The file (schema ``"sindyc-ev/surrogate"``, version :data:`SCHEMA_VERSION`)
holds: kind, dt, the identified system (``system``: name, source —
``"registry"`` or ``"file:PATH:NAME"`` — and parameters; ``model_name`` repeats
the name), the full state names and units, the learned and library states,
input names and units, bounds (state, input, enforced by the plant), known
kinematics, solver scales and application roles, the library (variables,
feature names, integer powers, the factor offsets — feature ``k`` =
``Π_j (q_j + offsets[k][j]) ** powers[k][j]``, times sines / cosines for a
Fourier library, a column scale ``feature_gains[k]``, and for an expression feature its text
in the grammar of :mod:`.expressions`, parsed on load and never executed), the coefficients in scaled coordinates, the scaling
(``x_center``, ``x_scale`` of the library states, ``u_scale``, ``y_scale`` of the
learned states), the training data's range per state and input
(``training_envelope``: ``{name: [min, max]}``, or ``null`` when unknown; files
without it load with no envelope), provenance, and for a linear library the
full-state matrices ``A, B, c`` (continuous and zero-order-hold discrete at
``dt_s``) in the units of the names.

Versions 1 and 2 (EV models only: every state but ``s_m`` learned, ``ds/dt = v``
known) still load.

Loading checks every field before building the surrogate (:func:`surrogate_from_dict`): its
type, the lengths that must agree (scaling vectors, coefficient matrix, library arrays),
finite coefficients and scales, ``dt_s > 0``, a library name that CasADi accepts, and a
finite right-hand side at ``x0``; a problem raises :class:`SurrogateFileError` (an
:class:`~sindyc_ev.errors.IdentificationError` and a :class:`~sindyc_ev.errors.DataError`)
naming the field. The file itself is read by :func:`sindyc_ev.safe_load.read_json` (at most
50 MB, nested at most 64 levels).

Examples
--------
>>> import os, tempfile
>>> import numpy as np
>>> from sindyc_ev.systems.lotka_volterra import lotka_volterra, kaiser_forcing
>>> from sindyc_ev.simulation import simulate
>>> from sindyc_ev.identification import SINDyCEstimator, load_surrogate, save_surrogate
>>> lv = lotka_volterra()
>>> t = np.arange(0.0, 100.0, 0.1)
>>> tr = simulate(lv, t, lv.default_x0(), inputs=kaiser_forcing(t)[:, None])
>>> est = SINDyCEstimator(library="poly2", dt_s=0.1, thresholds=(1e-3,)).fit(
...     tr.states, u=tr.inputs, t=0.1, feature_names=["prey", "predator", "u"])
>>> with tempfile.TemporaryDirectory() as folder:
...     sur = load_surrogate(save_surrogate(est, os.path.join(folder, "surrogate.json")))
>>> sur.state_names
('prey', 'predator')
>>> # the true rhs at (60, 50), u = 1: 0.5*60 - 0.025*60*50 = -45 and 0.005*60*50 - 0.5*50 + 1 = -9
>>> np.round(sur.rhs(np.array([60.0, 50.0]), np.array([1.0])), 1).tolist()
[-45.0, -9.0]
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Literal, NoReturn, TypeGuard, overload

import numpy as np

from sindyc_ev.errors import DataError
from sindyc_ev.identification.errors import IdentificationError
from sindyc_ev.identification.features import FeatureSpec
from sindyc_ev.identification.libraries import check_library_name
from sindyc_ev.identification.surrogate import Surrogate
from sindyc_ev.io import write_json
from sindyc_ev.safe_load import read_json, snippet

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "SUPPORTED_VERSIONS",
    "SurrogateFileError",
    "surrogate_to_dict",
    "surrogate_from_dict",
    "save_surrogate",
    "load_surrogate",
]


class SurrogateFileError(IdentificationError, DataError):
    """A surrogate file (or dict) that cannot be used; the message names the field.

    Both an :class:`~sindyc_ev.errors.IdentificationError` (what loading a surrogate always
    raised) and a :class:`~sindyc_ev.errors.DataError` (the input is malformed).
    """


SCHEMA = "sindyc-ev/surrogate"
SCHEMA_VERSION = 3
#: Versions :func:`surrogate_from_dict` reads. Version 1 had no ``library.offsets``; versions
#: 1 and 2 describe an EV model (no ``system``, no bounds, units or kinematics: those are the
#: registered model's).
SUPPORTED_VERSIONS = (1, 2, 3)

_REQUIRED = ("kind", "dt_s", "learned_state_names", "input_names", "library", "coefficients", "scaling")


def _mat(a):
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _bounds(b: dict) -> dict:
    return {k: [None if not np.isfinite(lo) else lo, None if not np.isfinite(hi) else hi] for k, (lo, hi) in b.items()}


def _linear_block(sur: Surrogate):
    if not sur.is_linear:
        return None
    mats = sur.linear_matrices()
    return {
        "state_names": list(sur.state_names),
        "input_names": list(sur.input_names),
        "continuous": None if mats["continuous"] is None else {k: _mat(v) for k, v in mats["continuous"].items()},
        "discrete": {
            "A": _mat(mats["discrete"]["A"]),
            "B": _mat(mats["discrete"]["B"]),
            "c": _mat(mats["discrete"]["c"]),
            "dt_s": sur.dt_s,
            "method": "zoh (matrix exponential)" if sur.kind == "continuous" else "identified",
        },
        "form": "xdot = A x + B u + c ; x[k+1] = A_d x[k] + B_d u[k] + c_d",
    }


def surrogate_to_dict(sur: Surrogate) -> dict:
    """Plain JSON-ready dictionary of a surrogate."""
    if sur.features_spec is None:
        raise IdentificationError(
            f"the {sur.library} library has no closed form sindyc-ev can write (polynomial and "
            "Fourier features, their sums and products, and the system's product and expression features); "
            "this surrogate cannot be saved — use a registered library or spec (e.g. poly2+fourier2, "
            "linear+features with ExpressionFeature) to export it"
        )
    names = list(sur.state_names)
    system = dict(sur.system_info)
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "kind": sur.kind,
        "dt_s": sur.dt_s,
        "substeps": sur.substeps,
        "system": {"name": system.get("name"), "source": system.get("source"), "params": system.get("params", {})},
        "model_name": sur.model_name,
        "params": system.get("params", {}),
        "state_names": names,
        "state_units": list(sur.state_units),
        "learned_state_names": list(sur.learned_state_names),
        "library_state_names": list(sur.library_state_names),
        "input_names": list(sur.input_names),
        "input_units": list(sur.input_units),
        "disturbance_names": list(sur.disturbance_names),
        "units": {n: u for n, u in zip(names + list(sur.input_names), list(sur.state_units) + list(sur.input_units))},
        "state_bounds": _bounds(sur.state_bounds),
        "input_bounds": _bounds(sur.input_bounds),
        "enforced_bounds": _bounds(sur.enforced_bounds),
        "enforced": "step() projects the state onto enforced_bounds (what the plant keeps by itself)",
        "kinematics": dict(sur.kinematics),
        "kinematics_form": "d(state)/dt = rate_state for each entry (known, not learned); a discrete "
        "surrogate advances such a state by the trapezoid of its rate",
        "shifts": dict(sur.shifts),
        "shifts_form": "state[k+1] = source[k] for each entry (delay coordinates: known, exact, not learned)",
        "scales": dict(sur.scales),
        "roles": dict(sur.roles),
        "x0": sur.x0.tolist(),
        "column_order": list(sur.column_order),
        "fit_exclusion": sur.fit_exclusion,
        "library": {
            "name": sur.library,
            "variables": list(sur.library_state_names) + list(sur.input_names),
            "feature_names": sur.feature_names,
            **sur.features_spec.to_dict(),
            "form": "q = (z, w); feature k = prod_j (q_j + offsets[k][j]) ** powers[k][j]"
            " * sin(sin_frequencies[k][j] q_j) * cos(cos_frequencies[k][j] q_j)"
            " * ((q_j + offsets[k][j])^2 + smooth_widths[k][j]^2) ** (smooth_exponents[k][j] / 2)"
            " (trigonometric factors only where the frequency is not 0, smooth real powers"
            " only where the exponent is not 0), times feature_gains[k] (column scales, 1 when absent)"
            " and, for the rows of expression_features, its expression of the physical variables",
        },
        "coefficients": sur.coef.tolist(),
        "scaling": {
            "x_center": sur.x_center.tolist(),
            "x_scale": sur.x_scale.tolist(),
            "u_scale": sur.u_scale.tolist(),
            "y_scale": sur.y_scale.tolist(),
            "form": (
                "z = (x_library - x_center)/x_scale, w = u/u_scale; "
                + ("dx_learned/dt" if sur.kind == "continuous" else "x[k+1] - x[k] (learned)")
                + " = y_scale * (Theta(z, w) @ coefficients.T)"
            ),
        },
        "linear": _linear_block(sur),
        "training_envelope": None if sur.envelope is None else {k: [lo, hi] for k, (lo, hi) in sur.envelope.items()},
        "info": sur.info,
    }


def _unbounds(b) -> dict:
    return {k: (-np.inf if lo is None else lo, np.inf if hi is None else hi) for k, (lo, hi) in (b or {}).items()}


def _legacy_fields(data: dict) -> dict:
    """Versions 1 and 2: an EV model; names, units, bounds and kinematics are the registered model's."""
    from sindyc_ev.systems import make_system

    name = data["model_name"]  # (required and checked by _check_fields for these versions)
    model = make_system(name, data.get("params") or None)
    learned = list(data["learned_state_names"])
    kin = {k: v for k, v in model.kinematics.items() if k not in learned}
    return {
        "state_names": model.state_names,
        "state_units": model.state_units,
        "input_units": model.input_units,
        "library_state_names": learned,
        "state_bounds": model.state_bounds,
        "input_bounds": model.input_bounds,
        "enforced_bounds": model.enforced_bounds,
        "kinematics": kin,
        "scales": model.scales,
        "roles": model.roles,
        "x0": model.default_x0(),
        "column_order": model.column_order,
        "system": {"name": name, "source": "registry", "params": data.get("params", {})},
    }


#: Most RK4 sub-steps a surrogate file may ask for (the estimator writes 2).
MAX_SUBSTEPS = 1000
_FIX = "; re-export it with `sindyc-ev identify`, or correct that field"


class _Fields:
    """Type checks of a surrogate dict's fields; each failure names the field (``a.b[2]``)."""

    def __init__(self, data: dict, source: str):
        self.data, self.source = data, source

    def fail(self, name: str, want: str, got) -> NoReturn:
        raise SurrogateFileError(f"{self.source}: field {name!r} must be {want}, got {snippet(got)}{_FIX}")

    def get(self, name: str, *, optional: bool = False):
        node = self.data
        for part in name.split("."):
            if not isinstance(node, dict):
                self.fail(name.rsplit(".", 1)[0], "an object", node)
            if part not in node:
                if optional:
                    return None
                raise SurrogateFileError(f"{self.source}: missing field {name!r}{_FIX}")
            node = node[part]
        return node

    def obj(self, name, *, optional=True) -> dict | None:
        v = self.get(name, optional=optional)
        if v is None and optional:
            return None
        if not isinstance(v, dict):
            self.fail(name, "an object {...}" + (" or null" if optional else ""), v)
        return v

    @overload
    def text(self, name: str, *, optional: Literal[False] = ...) -> str: ...
    @overload
    def text(self, name: str, *, optional: bool) -> str | None: ...

    def text(self, name, *, optional=False) -> str | None:
        v = self.get(name, optional=optional)
        if v is None and optional:
            return None
        if not isinstance(v, str) or not v:
            self.fail(name, "a non-empty string", v)
        return v

    @overload
    def names(self, name: str, *, optional: Literal[False] = ..., nonempty: bool = ...) -> list: ...
    @overload
    def names(self, name: str, *, optional: bool, nonempty: bool = ...) -> list | None: ...

    def names(self, name, *, optional=False, nonempty=False) -> list | None:
        v = self.get(name, optional=optional)
        if v is None and optional:
            return None
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v) or (nonempty and not v):
            self.fail(name, "a " + ("non-empty " if nonempty else "") + "list of strings", v)
        return v

    def numbers(self, name, *, length=None, positive=False, optional=False) -> list | None:
        v = self.get(name, optional=optional)
        if v is None and optional:
            return None
        if not isinstance(v, list) or not all(_is_number(x) for x in v):
            self.fail(name, "a list of numbers", v)
        bad = [i for i, x in enumerate(v) if not math.isfinite(x) or (positive and not x > 0)]
        if bad:
            self.fail(f"{name}[{bad[0]}]", "a finite number" + (" > 0" if positive else ""), v[bad[0]])
        if length is not None and len(v) != length:
            self.fail(name, f"a list of {length} numbers", v)
        return v

    def matrix(self, name, rows, cols, *, integers=False, optional=False) -> list | None:
        """A ``rows × cols`` list of lists of finite numbers (non-negative integers with ``integers``)."""
        v = self.get(name, optional=optional)
        if v is None and optional:
            return None
        kind = "non-negative integers" if integers else "finite numbers"
        shape = isinstance(v, list) and len(v) == rows and all(isinstance(row, list) and len(row) == cols for row in v)
        if not shape:
            raise SurrogateFileError(
                f"{self.source}: field {name!r} must have shape ({rows}, {cols}), a list of "
                f"{rows} rows of {cols} {kind}; got {snippet(v)}{_FIX}"
            )
        for i, row in enumerate(v):
            for j, x in enumerate(row):
                ok = (
                    (isinstance(x, int) and not isinstance(x, bool) and x >= 0)
                    if integers
                    else (_is_number(x) and math.isfinite(x))
                )
                if not ok:
                    self.fail(f"{name}[{i}][{j}]", "a non-negative integer" if integers else "a finite number", x)
        return v

    def table(self, name, value_kind: str) -> None:
        """An optional object ``{name: value}``: values ``"str"``, ``"number"`` or ``"range"``
        (``[lower or null, upper or null]``; ``"finite-range"``: two finite numbers)."""
        v = self.obj(name)
        for key, item in (v or {}).items():
            if value_kind == "str":
                ok = isinstance(item, str)
            elif value_kind == "number":
                ok = _is_number(item)
            else:
                nullable = value_kind == "range"
                ok = (
                    isinstance(item, list)
                    and len(item) == 2
                    and all(
                        (x is None and nullable) or (_is_number(x) and (nullable or math.isfinite(x))) for x in item
                    )
                )
            if not ok:
                want = {
                    "str": "a string",
                    "number": "a number",
                    "range": "[lower, upper] (numbers or null)",
                    "finite-range": "[min, max] (finite numbers)",
                }
                self.fail(f"{name}.{key}", want[value_kind], item)


def _is_number(x) -> TypeGuard[int | float]:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


_PLAIN_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*(?:[ _.+-][A-Za-z0-9]+)*")


def _check_fields(data: dict, version: int, source: str) -> None:
    """Raise :class:`SurrogateFileError` naming the first field of ``data`` of the wrong type or size."""
    f = _Fields(data, source)
    if data.get("kind") not in ("continuous", "discrete"):
        f.fail("kind", "'continuous' or 'discrete'", data.get("kind"))
    dt = data.get("dt_s")
    if not _is_number(dt) or not (math.isfinite(dt) and dt > 0):
        f.fail("dt_s", "the sample time in s, a finite number > 0", dt)
    sub = data.get("substeps", 2)
    if isinstance(sub, bool) or not isinstance(sub, int) or not 1 <= sub <= MAX_SUBSTEPS:
        f.fail("substeps", f"an integer from 1 to {MAX_SUBSTEPS}", sub)
    learned = f.names("learned_state_names", nonempty=True)
    inputs = f.names("input_names")
    f.obj("params")
    f.text("model_name", optional=version >= 3)
    if version >= 3:
        f.names("state_names", nonempty=True)
        f.obj("system", optional=False)
        name = f.text("system.name")
        if not _PLAIN_NAME.fullmatch(name):
            f.fail("system.name", "a system name (letters and digits, single separators)", name)
        f.text("system.source", optional=True)
        f.obj("system.params")
        for key in ("state_units", "input_units", "column_order", "disturbance_names"):
            f.names(key, optional=True)
        for key in ("state_bounds", "input_bounds", "enforced_bounds"):
            f.table(key, "range")
        f.table("kinematics", "str")
        f.table("shifts", "str")
        f.table("roles", "str")
        f.table("scales", "number")
        f.numbers("x0", optional=True)
    library = f.names("library_state_names", optional=True) if version >= 3 else None
    n_lib = len(learned if library is None else library)
    f.obj("library", optional=False)
    check_library_name(f.get("library.name"), f"{source}: field 'library.name'", error=SurrogateFileError)
    nvar = n_lib + len(inputs)
    powers = f.get("library.powers")
    n_feat = len(powers) if isinstance(powers, list) else 0
    f.matrix("library.powers", n_feat, nvar, integers=True)
    for key in ("sin_frequencies", "cos_frequencies"):
        f.matrix(f"library.{key}", n_feat, nvar, integers=True, optional=True)
    for key in ("offsets", "smooth_exponents", "smooth_widths"):
        f.matrix(f"library.{key}", n_feat, nvar, optional=True)
    f.numbers("library.feature_gains", length=n_feat, positive=True, optional=True)
    expr = f.obj("library.expression_features")
    if expr is not None:
        f.names("library.expression_features.expressions")
        f.names("library.expression_features.variables")
        f.numbers("library.expression_features.rows")
        f.numbers("library.expression_features.centers", length=nvar)
        f.numbers("library.expression_features.scales", length=nvar, positive=True)
        _check_expressions(expr, source)
    f.matrix("coefficients", len(learned), n_feat)
    f.obj("scaling", optional=False)
    f.numbers("scaling.x_center", length=n_lib)
    f.numbers("scaling.x_scale", length=n_lib, positive=True)
    f.numbers("scaling.u_scale", length=len(inputs), positive=True)
    f.numbers("scaling.y_scale", length=len(learned), positive=True)
    for key in ("fit_exclusion", "info"):
        f.obj(key)
    f.table("training_envelope", "finite-range")


def _check_expressions(block: dict, source: str) -> None:
    """Each stored expression parses in the feature grammar over the stored variables (never executed)."""
    from sindyc_ev.identification.expressions import ExpressionError, parse

    for i, text in enumerate(block["expressions"]):
        try:
            parse(text, block["variables"], label="expression")
        except ExpressionError as exc:
            raise SurrogateFileError(
                f"{source}: field 'library.expression_features.expressions[{i}]' is not a feature expression: "
                f"{exc.reason or exc}{_FIX}"
            ) from None


def _check_finite(sur: Surrogate, source: str) -> None:
    """Refuse a surrogate whose right-hand side at its ``x0`` overflows (huge coefficients or scales)."""
    x = np.asarray(sur.x0, dtype=float)
    with np.errstate(all="ignore"):
        values = sur.rhs(x, np.zeros(sur.n_inputs))
    if not np.all(np.isfinite(values)):
        raise SurrogateFileError(
            f"{source}: the surrogate's right-hand side at x0 is not finite ({snippet(values.tolist())}): "
            "its coefficients or scaling overflow" + _FIX
        )


def surrogate_from_dict(data: dict, source: str = "surrogate") -> Surrogate:
    """Inverse of :func:`surrogate_to_dict`, with schema checks.

    Every field is checked first (type, length, finite values; see the module docstring), so
    that a bad file fails here with a message naming the field, not later in a solver.

    Raises
    ------
    SurrogateFileError
        Not a version-1..3 sindyc-ev surrogate, a missing or malformed field (named).
    """
    if not isinstance(data, dict):
        raise SurrogateFileError(f"{source}: expected a JSON object, got {type(data).__name__}")
    if data.get("schema") != SCHEMA:
        raise SurrogateFileError(
            f"{source}: schema is {data.get('schema')!r}, expected {SCHEMA!r}; this is not a "
            "sindyc-ev surrogate file (write one with `sindyc-ev identify`)"
        )
    version = data.get("schema_version")
    if isinstance(version, bool) or version not in SUPPORTED_VERSIONS:
        raise SurrogateFileError(
            f"{source}: schema_version {version!r} is not supported (this sindyc-ev reads "
            f"versions {', '.join(map(str, SUPPORTED_VERSIONS))}); re-export the surrogate "
            "with this version"
        )
    missing = [k for k in _REQUIRED + (("state_names", "system") if version >= 3 else ("model_name",)) if k not in data]
    if missing:
        raise SurrogateFileError(f"{source}: missing key(s) {missing}")
    _check_fields(data, version, source)
    try:
        if version >= 3:
            meta = {
                "state_names": data["state_names"],
                "state_units": data.get("state_units"),
                "input_units": data.get("input_units"),
                "library_state_names": data.get("library_state_names", data["learned_state_names"]),
                "state_bounds": _unbounds(data.get("state_bounds")),
                "input_bounds": _unbounds(data.get("input_bounds")),
                "enforced_bounds": _unbounds(data.get("enforced_bounds")),
                "kinematics": data.get("kinematics") or {},
                "shifts": data.get("shifts") or {},
                "scales": data.get("scales") or {},
                "roles": data.get("roles") or {},
                "x0": data.get("x0"),
                "column_order": data.get("column_order"),
                "system": data["system"],
                "disturbance_names": data.get("disturbance_names") or (),
            }
        else:
            meta = _legacy_fields(data)
        lib, sc = data["library"], data["scaling"]
        nvar = len(meta["library_state_names"]) + len(data["input_names"])
        if version == 1:
            lib = dict(lib, offsets=None)
        features = FeatureSpec.from_dict(lib, nvar)
        sur = Surrogate(
            kind=data["kind"],
            dt_s=data["dt_s"],
            input_names=data["input_names"],
            learned_state_names=data["learned_state_names"],
            features=features,
            coef=data["coefficients"],
            x_center=sc["x_center"],
            x_scale=sc["x_scale"],
            u_scale=sc["u_scale"],
            y_scale=sc["y_scale"],
            library=lib["name"],
            feature_names=lib.get("feature_names"),
            substeps=data.get("substeps", 2),
            fit_exclusion=data.get("fit_exclusion"),
            info=data.get("info"),
            envelope=data.get("training_envelope"),
            **meta,
        )
    except IdentificationError as exc:
        raise SurrogateFileError(f"{source}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise SurrogateFileError(f"{source}: malformed surrogate ({type(exc).__name__}: {snippet(str(exc))})") from None
    _check_finite(sur, source)
    return sur


def save_surrogate(surrogate, path: str | Path) -> Path:
    """Write a :class:`Surrogate` (or a fitted estimator's) to ``path`` as JSON, atomically."""
    sur = surrogate.to_surrogate() if hasattr(surrogate, "to_surrogate") else surrogate
    return write_json(path, surrogate_to_dict(sur))


def load_surrogate(path: str | Path) -> Surrogate:
    """Load a surrogate written by :func:`save_surrogate`.

    Raises
    ------
    SurrogateFileError
        (an ``IdentificationError``) Missing file, a folder (give ``.../surrogate.json``), an
        unreadable file, more than 50 MB, not JSON, nested too deep, wrong schema or version,
        malformed content (the field named).
    """
    path = Path(path)
    data = read_json(path, "surrogate file", error=SurrogateFileError)
    return surrogate_from_dict(data, str(path))
