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

A user may instead pass any pysindy ``BaseFeatureLibrary`` instance; polynomial,
Fourier, their sums and products export to closed form, anything else is used
through pysindy itself (numpy only, not exportable to JSON or CasADi).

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

import numpy as np

from sindyc_ev.errors import IdentificationError, UsageError
from sindyc_ev.identification.features import FeatureSpec, product_spec, spec_of
from sindyc_ev.registry import Registry

__all__ = ["LIBRARIES", "LibraryPlan", "library_label", "check_library_name"]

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


def check_library_name(name, where: str = "library", *, error=UsageError) -> str:
    """``name`` if it is a registered library or a plain name (letters, digits, single ``_`` or
    ``-``, at most 64 characters); otherwise ``error`` listing the registered libraries.

    >>> check_library_name("poly2")
    'poly2'
    >>> check_library_name("poly 2")
    Traceback (most recent call last):
    ...
    sindyc_ev.errors.UsageError: library: 'poly 2' is not a library name; the registered libraries are linear, poly2, poly3, physics, linear+features, physics-convection (a surrogate file may also name another library with letters, digits and single _ or -)
    """
    if isinstance(name, str) and (name in LIBRARIES or (len(name) <= 64 and _PLAIN_LIBRARY_NAME.fullmatch(name))):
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
    variables : list of str
        Library states, then inputs.
    n_states : int
        How many of ``variables`` are states.
    inputs_linear : bool
    product_features : tuple of ProductFeature
    optional_features : dict name -> tuple of ProductFeature
        The system's optional features; a registered library with ``optional=NAME`` adds them.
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
        self.product_features = tuple(product_features)
        if isinstance(library, str):
            if library not in LIBRARIES:
                raise UsageError(f"unknown library {library[:40]!r}; choose one of: {', '.join(LIBRARIES.names())}")
            entry = LIBRARIES.get(library)
            self.degree = int(entry.degree)
            self.products = bool(entry.products)
            if self.products and self.inputs_linear:
                raise IdentificationError(f"library={library!r} has input products by design; use inputs_linear=False")
            extra = entry.info.get("optional")
            if extra is not None:
                offered = dict(optional_features or {}).get(extra)
                if not offered:
                    raise IdentificationError(
                        f"library={library!r} adds the system's optional {extra!r} features, and this system "
                        f"offers none (FitHints(optional_features={{{extra!r}: ...}})); use physics"
                    )
                self.product_features = self.product_features + tuple(offered)
            if self.products:
                self._used = [f for f in self.product_features if all(v in self.variables for v in f.variables)]
                if not self._used:
                    raise IdentificationError(
                        f"library={library!r} adds the product features its system declares, and this "
                        f"system declares none over {self.variables}; use poly2 or poly3, or declare "
                        "FitHints(product_features=...) in the System"
                    )
        else:
            from pysindy.feature_library.base import BaseFeatureLibrary

            if not isinstance(library, BaseFeatureLibrary):
                raise IdentificationError(
                    f"library must be one of {', '.join(LIBRARIES.names())} or a "
                    f"pysindy feature library, got {library!r}"
                )
            if inputs_linear:
                raise IdentificationError("inputs_linear applies to the registered libraries only")

    @property
    def is_polynomial(self) -> bool:
        """True for the registered libraries (a reparametrisation-invariant function space)."""
        return isinstance(self.library, str)

    def build(self, centers=None, scales=None):
        """A new, unfitted pysindy library (CustomLibrary cannot be cloned: always build anew)."""
        import pysindy as ps

        if not isinstance(self.library, str):
            return copy.deepcopy(self.library)
        n_total = len(self.variables)
        if self.products:
            spec, used = product_spec(self._used, self.variables, centers, scales)
            col_names = [n for n in self.variables if any(n in f.variables for f in used)]
            cols = [self.variables.index(n) for n in col_names]
            funcs, names = [], []
            for k, feat in enumerate(used):
                powers = tuple(int(spec.powers[k, c]) for c in cols)
                shifts = tuple(float(spec.offsets[k, c]) for c in cols)
                smooth = tuple((float(spec.smooth_exp[k, c]), float(spec.smooth_width[k, c])) for c in cols)
                funcs.append(_product_function(powers, shifts, smooth))
                names.append(_constant_name(feat.name, len(cols)))
            return ps.GeneralizedLibrary(
                [
                    ps.PolynomialLibrary(degree=self.degree, include_bias=True),
                    ps.CustomLibrary(
                        library_functions=funcs, function_names=names, interaction_only=True, include_bias=False
                    ),
                ],
                inputs_per_library=[list(range(n_total)), cols],
            )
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
        if isinstance(self.library, str) and self.products:
            poly = fitted.libraries_full_[0]
            base = FeatureSpec.polynomial(np.asarray(poly.powers_, dtype=int))
            extra, _ = product_spec(self._used, self.variables, centers, scales)
            return FeatureSpec.concat([base, extra])
        spec = spec_of(fitted, n)
        if spec is None and isinstance(self.library, str):  # pragma: no cover - registered ones are exact
            raise IdentificationError(f"internal: no closed form for the {self.library} library")
        return spec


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


def _product_function(powers, shifts, smooth=None):
    """``Π_j (q_j + o_j) ** p_j · ((q_j + o_j)² + w_j²)^(a_j/2)`` over the CustomLibrary's columns."""
    smooth = smooth or [(0.0, 0.0)] * len(powers)
    terms = [(j, int(p), float(o)) for j, (p, o) in enumerate(zip(powers, shifts)) if p]
    reals = [(j, float(o), a, w) for j, (o, (a, w)) in enumerate(zip(shifts, smooth)) if a]

    def feature(*q):
        out = 1.0
        for j, p, o in terms:
            out = out * (q[j] + o) ** p
        for j, o, a, w in reals:
            out = out * ((q[j] + o) ** 2 + w * w) ** (0.5 * a)
        return out

    return _fixed_arity(feature, len(powers))


def _constant_name(name, n_args):
    return _fixed_arity(lambda *q: name, n_args)
