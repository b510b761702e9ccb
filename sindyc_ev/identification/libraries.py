"""SINDyC feature libraries: the registered ones, and any pysindy library a user passes.

:data:`LIBRARIES` registers the named libraries (``linear``, ``poly2``,
``poly3``, ``physics``). Each builds a pysindy library over the variables
``q = (library states, inputs)`` (scaled by the estimator) and says how to
write its features in closed form (:class:`~.features.FeatureSpec`), so the
fitted surrogate evaluates without pysindy and as CasADi.

``physics`` is the degree-2 polynomial plus the product features the *system*
declares (:attr:`~sindyc_ev.system.FitHints.product_features`; the EV models
declare the electrical-power products of the battery current and Joule heat):
a pysindy ``GeneralizedLibrary`` of a ``PolynomialLibrary`` and a
``CustomLibrary``. A system that declares none cannot use it.

A *spec* composes the parts (:func:`parse_library`, :data:`SPEC_GRAMMAR`):
``BASE[+fourierN][+features]``, e.g. ``poly2+fourier2`` or ``linear+fourier1+features``;
``features`` adds the system's product and expression features
(:class:`~.features.ExpressionFeature`), each scaled to unit size for the regression
(:func:`~.features.feature_gains`). Every name and spec has a closed form.

A user may instead pass any pysindy ``BaseFeatureLibrary`` instance; polynomial,
Fourier, their sums and products export to closed form, anything else is used
through pysindy itself (numpy only, not exportable to JSON or CasADi), and
:func:`~.pipeline.identify` refuses it before the fit (:func:`closed_form_problem`).

Examples
--------
>>> from sindyc_ev.identification.libraries import LIBRARIES
>>> LIBRARIES.names()
('linear', 'poly2', 'poly3', 'physics', 'linear+features', 'physics-convection')
>>> LIBRARIES.get("poly3").degree
3
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import IdentificationError, UsageError
from sindyc_ev.identification.features import (
    ExpressionFeature,
    FeatureSpec,
    as_features,
    feature_gains,
    feature_label,
    product_spec,
    spec_of,
)
from sindyc_ev.registry import Registry

__all__ = [
    "LIBRARIES",
    "LibraryPlan",
    "LibrarySpec",
    "library_label",
    "check_library_name",
    "parse_library",
    "is_library_spec",
    "SPEC_GRAMMAR",
]

#: Registered libraries: ``info["degree"]`` of the polynomial part, ``info["products"]``
#: whether the system's product features are added.
LIBRARIES = Registry("library")
LIBRARIES.add("linear", description="affine in states and inputs (the QP-MPC model)", degree=1, products=False)
LIBRARIES.add("poly2", description="polynomial of degree 2, cross terms such as F·v included", degree=2, products=False)
LIBRARIES.add("poly3", description="polynomial of degree 3", degree=3, products=False)
LIBRARIES.add(
    "physics",
    description="degree 2 plus the product features the system declares (EV: powers of F·v, Joule heat)",
    degree=2,
    products=True,
)
LIBRARIES.add(
    "linear+features",
    description="affine in states and inputs plus the product features the system "
    "declares (a small physics library, e.g. the tanks' sqrt(h))",
    degree=1,
    products=True,
)
LIBRARIES.add(
    "physics-convection",
    description="physics plus the system's optional convection features "
    "(thermal EV: h(v) = (v² + w²)^(0.89/2), h(v)·T)",
    degree=2,
    products=True,
    optional="convection",
)


#: A library name a surrogate may carry besides the registered ones (e.g. a pysindy class name such as
#: ``PolynomialLibrary``): letters and digits with single separators. It becomes part of CasADi
#: function names, which refuse repeated or leading separators (``"poly  2"`` failed in CasADi).
_PLAIN_LIBRARY_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*(?:[_-][A-Za-z0-9]+)*")


#: Highest polynomial degree and Fourier frequency count of a ``--library`` spec.
MAX_SPEC_DEGREE, MAX_SPEC_FREQUENCIES = 4, 9

_SPEC_PART = re.compile(
    r"(?P<poly>poly(?P<degree>\d+))|(?P<linear>linear)|(?P<fourier>fourier(?P<n>\d+))|(?P<features>features)"
)

SPEC_GRAMMAR = (
    "BASE[+fourierN][+features] (BASE linear or poly2 .. poly4, N = 1 .. 9; features: the system's and "
    '--features), e.g. poly2+fourier2 (docs/identification.md, "Libraries: specs")'
)


@dataclass(frozen=True)
class LibrarySpec:
    """What a library name asks for: the polynomial degree, Fourier frequencies, system features."""

    degree: int
    fourier: int = 0
    products: bool = False
    optional: str | None = None


def parse_library(name, *, error=UsageError) -> LibrarySpec:
    """The :class:`LibrarySpec` of a registered name or of a spec ``BASE[+fourierN][+features]``.

    >>> parse_library("poly2+fourier2")
    LibrarySpec(degree=2, fourier=2, products=False, optional=None)
    >>> parse_library("physics")
    LibrarySpec(degree=2, fourier=0, products=True, optional=None)
    >>> parse_library("poly2+fourier")
    Traceback (most recent call last):
    ...
    sindyc_ev.errors.UsageError: library 'poly2+fourier': 'fourier' is not a part of a library spec; give a registered name (linear, poly2, poly3, physics, linear+features, physics-convection) or BASE[+fourierN][+features] (BASE linear or poly2 .. poly4, N = 1 .. 9; features: the system's and --features), e.g. poly2+fourier2 (docs/identification.md, "Libraries: specs")
    """
    if isinstance(name, str) and name in LIBRARIES:
        entry = LIBRARIES.get(name)
        return LibrarySpec(int(entry.degree), 0, bool(entry.products), entry.info.get("optional"))
    shown = repr(name) if len(repr(name)) <= 40 else repr(name)[:40] + "…"
    if not isinstance(name, str) or len(name) > 64 or not name:
        raise error(f"library {shown} is not a library name; give a registered name or {SPEC_GRAMMAR}")
    degree, fourier, products = None, 0, False

    def refuse(why: str):
        raise error(
            f"library {shown}: {why}; give a registered name ({', '.join(LIBRARIES.names())}) or {SPEC_GRAMMAR}"
        )

    for i, part in enumerate(name.split("+")):
        m = _SPEC_PART.fullmatch(part)
        if m is None:
            refuse(f"{part!r} is not a part of a library spec")
        assert m is not None
        if m["poly"] or m["linear"]:
            if i != 0:
                refuse(f"the polynomial base {part!r} must come first")
            degree = 1 if m["linear"] else int(m["degree"])
            if not 2 <= degree <= MAX_SPEC_DEGREE and not m["linear"]:
                refuse(f"degree {m['degree']} is out of range")
        elif i == 0:
            refuse(f"it must start with its polynomial base (linear or polyD), not {part!r}")
        elif m["fourier"]:
            if fourier:
                refuse("fourierN is given twice")
            fourier = int(m["n"])
            if not 1 <= fourier <= MAX_SPEC_FREQUENCIES:
                refuse(f"{fourier} Fourier frequencies are out of range")
        else:
            if products:
                refuse("features is given twice")
            products = True
    assert degree is not None
    return LibrarySpec(degree, fourier, products)


def is_library_spec(name) -> bool:
    """True for a registered name or a valid spec (:func:`parse_library`)."""
    try:
        parse_library(name)
    except UsageError:
        return False
    return True


def check_library_name(name, where: str = "library", *, error=UsageError) -> str:
    """``name`` if it is a registered library, a library spec or a plain name (letters, digits, single
    ``_`` or ``-``, at most 64 characters); otherwise ``error`` listing the registered libraries.

    >>> check_library_name("poly2")
    'poly2'
    >>> check_library_name("poly 2")
    Traceback (most recent call last):
    ...
    sindyc_ev.errors.UsageError: library: 'poly 2' is not a library name; the registered libraries are linear, poly2, poly3, physics, linear+features, physics-convection (a surrogate file may also name another library with letters, digits and single _ or -)
    """
    if isinstance(name, str) and (
        name in LIBRARIES or (len(name) <= 64 and (_PLAIN_LIBRARY_NAME.fullmatch(name) or is_library_spec(name)))
    ):
        return name
    shown = repr(name) if len(repr(name)) <= 40 else repr(name)[:40] + "…"
    raise error(
        f"{where}: {shown} is not a library name; the registered libraries are "
        f"{', '.join(LIBRARIES.names())} (a surrogate file may also name another library with letters, "
        "digits and single _ or -)"
    )


def library_label(library) -> str:
    """A short name for a library argument (a registered name or a pysindy instance)."""
    return library if isinstance(library, str) else type(library).__name__


class LibraryPlan:
    """How to build one library over given variables, and to express it in closed form.

    Parameters
    ----------
    library : str or pysindy BaseFeatureLibrary
        A registered name, a spec (:func:`parse_library`) or a pysindy library.
    variables : list of str
        Library states, then inputs.
    n_states : int
        How many of ``variables`` are states.
    inputs_linear : bool
    product_features : tuple of ProductFeature or ExpressionFeature (or str)
        The system's declared features (a string is an :class:`~.features.ExpressionFeature`).
    optional_features : dict name -> tuple of ProductFeature
        The system's optional features; a registered library with ``optional=NAME`` adds them.

    Expression features are traced and checked here, before any fit: one that has no closed form
    (or names a variable that is not in the library) is refused with the reason.
    """

    def __init__(
        self,
        library,
        variables,
        n_states: int,
        *,
        inputs_linear: bool = False,
        product_features=(),
        optional_features=None,
    ):
        self.library = library
        self.variables = list(variables)
        self.n_states = int(n_states)
        self.inputs_linear = bool(inputs_linear)
        self.product_features = as_features(product_features)
        self.fourier = 0
        self.gains = None
        self.scaled_features: dict = {}
        self.zero_features: list = []
        if isinstance(library, str):
            entry = parse_library(library, error=IdentificationError)
            self.degree = int(entry.degree)
            self.products = bool(entry.products)
            self.fourier = int(entry.fourier)
            if (self.products or self.fourier) and self.inputs_linear:
                raise IdentificationError(f"library={library!r} has input products by design; use inputs_linear=False")
            extra = entry.optional
            if extra is not None:
                offered = dict(optional_features or {}).get(extra)
                if not offered:
                    raise IdentificationError(
                        f"library={library!r} adds the system's optional {extra!r} features, and this system "
                        f"offers none (FitHints(optional_features={{{extra!r}: ...}})); use physics"
                    )
                self.product_features = self.product_features + as_features(offered)
            if self.products:
                from sindyc_ev.identification.expressions import check_names, parse

                for given in product_features:  # a text feature names library variables only (never dropped)
                    if isinstance(given, str):
                        check_names(parse(given), self.variables, given)
                self.product_features = tuple(
                    f.resolved(self.variables) if isinstance(f, ExpressionFeature) else f for f in self.product_features
                )
                self._used = [f for f in self.product_features if all(v in self.variables for v in f.variables)]
                if not self._used:
                    raise IdentificationError(
                        f"library={library!r} adds the product features its system declares, and this "
                        f"system declares none over {self.variables}; use poly2 or poly3, or declare "
                        "FitHints(product_features=...) in the System (or give --features)"
                    )
        else:
            from pysindy.feature_library.base import BaseFeatureLibrary

            if not isinstance(library, BaseFeatureLibrary):
                raise IdentificationError(
                    f"library must be one of {', '.join(LIBRARIES.names())}, a library spec or a "
                    f"pysindy feature library, got {library!r}"
                )
            if inputs_linear:
                raise IdentificationError("inputs_linear applies to the registered libraries only")

    @property
    def is_polynomial(self) -> bool:
        """True for the registered libraries and specs (a reparametrisation-invariant function space)."""
        return isinstance(self.library, str)

    def export_problem(self) -> str | None:
        """Why this library has no closed form (None: it has one). Checked before a fit: a pysindy
        library is fitted on probe data and translated (:func:`~.features.spec_of`)."""
        if isinstance(self.library, str):
            return None
        n = len(self.variables)
        probe = np.random.default_rng(12345).uniform(-1.5, 1.5, (40, n))
        try:
            lib = copy.deepcopy(self.library).fit(probe)
        except Exception as exc:  # noqa: BLE001 - a library that cannot even be fitted has no closed form
            return f"the {library_label(self.library)} library cannot be fitted on probe data ({exc})"
        if spec_of(lib, n, probe=probe) is None:
            return (
                f"the {library_label(self.library)} library has no closed form sindyc-ev can write (polynomial "
                "and Fourier libraries, their sums, products and GeneralizedLibrary have one): it could not be "
                "exported, simulated by NMPC or linearised by LTV-QP; write its features as ExpressionFeature "
                "(text or an smath function) in FitHints(product_features=...) and use linear+features"
            )
        return None

    def _feature_spec(self, centers, scales):
        return product_spec(self._used, self.variables, centers, scales, self.gains)

    def build(self, centers=None, scales=None, data=None):
        """A new, unfitted pysindy library (CustomLibrary cannot be cloned: always build anew).

        With ``data`` (the scaled training variables), the column scales of the system's features are
        computed first (:func:`~.features.feature_gains`) and kept for later builds.
        """
        import pysindy as ps

        if not isinstance(self.library, str):
            return copy.deepcopy(self.library)
        n_total = len(self.variables)
        if self.products and data is not None:
            self.gains = None
            raw, used = self._feature_spec(centers, scales)
            self.gains, self.scaled_features, self.zero_features = feature_gains(raw, used, np.asarray(data))
        parts, inputs = [ps.PolynomialLibrary(degree=self.degree, include_bias=True)], [list(range(n_total))]
        if self.fourier:
            parts.append(ps.FourierLibrary(n_frequencies=self.fourier))
            inputs.append(list(range(n_total)))
        if self.products:
            spec, used = self._feature_spec(centers, scales)
            col_names = [n for n in self.variables if any(n in f.variables for f in used)]
            cols = [self.variables.index(n) for n in col_names]
            expr_rows = dict(spec.expressions)
            funcs, names = [], []
            for k, feat in enumerate(used):
                if k in expr_rows:
                    funcs.append(_row_function(spec, k, cols))
                else:
                    powers = tuple(int(spec.powers[k, c]) for c in cols)
                    shifts = tuple(float(spec.offsets[k, c]) for c in cols)
                    smooth = tuple((float(spec.smooth_exp[k, c]), float(spec.smooth_width[k, c])) for c in cols)
                    funcs.append(_product_function(powers, shifts, smooth, float(spec.gains[k])))
                names.append(_constant_name(feature_label(feat), len(cols)))
            parts.append(
                ps.CustomLibrary(
                    library_functions=funcs, function_names=names, interaction_only=True, include_bias=False
                )
            )
            inputs.append(cols)
        if len(parts) > 1:
            return ps.GeneralizedLibrary(parts, inputs_per_library=inputs)
        if not self.inputs_linear or self.degree == 1:
            return ps.PolynomialLibrary(degree=self.degree, include_bias=True)
        return ps.GeneralizedLibrary(
            [
                ps.PolynomialLibrary(degree=self.degree, include_bias=True),
                ps.PolynomialLibrary(degree=1, include_bias=False),
            ],
            inputs_per_library=[list(range(self.n_states)), list(range(self.n_states, n_total))],
        )

    def spec(self, fitted, centers=None, scales=None) -> FeatureSpec | None:
        """Closed form of the fitted library (None: only pysindy can evaluate it)."""
        n = len(self.variables)
        if isinstance(self.library, str) and (self.products or self.fourier):
            poly = fitted.libraries_full_[0]
            specs = [FeatureSpec.polynomial(np.asarray(poly.powers_, dtype=int))]
            if self.fourier:
                fourier = spec_of(fitted.libraries_full_[1], n)
                if fourier is None:  # pragma: no cover - pysindy's FourierLibrary is translated exactly
                    raise IdentificationError(f"internal: no closed form for the Fourier part of {self.library}")
                specs.append(fourier)
            if self.products:
                specs.append(self._feature_spec(centers, scales)[0])
            return FeatureSpec.concat(specs)
        spec = spec_of(fitted, n)
        if spec is None and isinstance(self.library, str):  # pragma: no cover - registered ones are exact
            raise IdentificationError(f"internal: no closed form for the {self.library} library")
        return spec


def _row_function(spec: FeatureSpec, k: int, cols):
    """Feature ``k`` of ``spec`` (an expression feature) as a function of the CustomLibrary's columns."""
    n = spec.n_variables

    def feature(*q):
        full = [np.zeros_like(np.asarray(q[0], dtype=float))] * n
        for c, value in zip(cols, q):
            full[c] = np.asarray(value, dtype=float)
        return spec.evaluate(np.stack(full, axis=-1))[..., k]

    return _fixed_arity(feature, len(cols))


def _fixed_arity(fn, n_args):
    """``fn(*q)`` as a function of exactly ``n_args`` positional arguments.

    pysindy's ``CustomLibrary`` counts a function's arguments with
    ``__code__.co_argcount`` (and feeds it that many columns), so ``*q`` will not do.
    """
    wrappers = {
        1: lambda a: fn(a),
        2: lambda a, b: fn(a, b),
        3: lambda a, b, c: fn(a, b, c),
        4: lambda a, b, c, d: fn(a, b, c, d),
        5: lambda a, b, c, d, e: fn(a, b, c, d, e),
        6: lambda a, b, c, d, e, f: fn(a, b, c, d, e, f),
        7: lambda a, b, c, d, e, f, g: fn(a, b, c, d, e, f, g),
        8: lambda a, b, c, d, e, f, g, h: fn(a, b, c, d, e, f, g, h),
    }
    if n_args not in wrappers:
        raise IdentificationError(f"product features may involve at most 8 variables, got {n_args}")
    return wrappers[n_args]


def _product_function(powers, shifts, smooth=None, gain=1.0):
    """``g Π_j (q_j + o_j) ** p_j · ((q_j + o_j)² + w_j²)^(a_j/2)`` over the CustomLibrary's columns."""
    smooth = smooth or [(0.0, 0.0)] * len(powers)
    terms = [(j, int(p), float(o)) for j, (p, o) in enumerate(zip(powers, shifts)) if p]
    reals = [(j, float(o), a, w) for j, (o, (a, w)) in enumerate(zip(shifts, smooth)) if a]

    def feature(*q):
        out = 1.0
        for j, p, o in terms:
            out = out * (q[j] + o) ** p
        for j, o, a, w in reals:
            out = out * ((q[j] + o) ** 2 + w * w) ** (0.5 * a)
        return out if gain == 1.0 else out * gain

    return _fixed_arity(feature, len(powers))


def _constant_name(name, n_args):
    return _fixed_arity(lambda *q: name, n_args)


def with_features(system, features):
    """A shallow copy of ``system`` whose :attr:`~sindyc_ev.system.FitHints.product_features` end with
    ``features`` (e.g. the ``--features`` of the command line, as texts or
    :class:`~.features.ExpressionFeature` s), each checked against the system's states and inputs.

    The system itself is not changed; the copy identifies under the same name.
    """
    from dataclasses import replace

    from sindyc_ev.identification.expressions import check_names, parse

    features = list(features)
    added = as_features(features)
    names = list(system.state_names) + list(system.input_names)
    for f, given in zip(added, features):
        text = given if isinstance(given, str) else None
        if isinstance(f, ExpressionFeature) and f.tree is not None:
            check_names(f.tree, names, text or f.label, label="--features feature")
        elif not isinstance(f, ExpressionFeature):
            check_names(parse(text or " * ".join(f.variables)), names, text, label="--features feature")
    out = copy.copy(system)
    out.fit_hints = replace(system.fit_hints, product_features=tuple(system.fit_hints.product_features) + added)
    return out


def library_argument(text: str) -> str:
    """``argparse`` type of ``--library``: a registered name or a spec (:func:`parse_library`)."""
    import argparse

    try:
        parse_library(text)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def closed_form_problem(library, n_variables: int) -> str | None:
    """Why ``library`` (a name, spec or pysindy library over ``n_variables``) has no closed form, or None."""
    if isinstance(library, str):
        return None
    names = [f"q{j}" for j in range(n_variables)]
    return LibraryPlan(library, names, n_variables).export_problem()


def feature_scaling(surrogate) -> dict:
    """``{feature name: gain}`` of the features a surrogate scaled (gain ≠ 1; see :func:`~.features.feature_gains`)."""
    spec = surrogate.features_spec
    if spec is None or not spec.has_gains:
        return {}
    names = surrogate.feature_names or [f"feature {k}" for k in range(spec.n_features)]
    return {names[k]: float(spec.gains[k]) for k in np.flatnonzero(spec.gains != 1.0)}
