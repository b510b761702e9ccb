"""Library features in closed form, evaluated without pysindy (numpy) and symbolically (CasADi).

A :class:`FeatureSpec` describes every feature of a fitted library over the
variables ``q`` (scaled library states, then scaled inputs) as a product of
factors::

    Θ_k(q) = Π_j (q_j + o_kj) ** powers[k, j] · sin(s[k, j] q_j) · cos(c[k, j] q_j)
                 · ((q_j + o_kj)² + w_kj²) ** (a_kj / 2)

(a sine or cosine factor only where its frequency is non-zero; the last, a
*smooth real power* ``|q_j + o|^a`` rounded off below ``w``, only where its
exponent ``a = smooth_exp[k, j]`` is non-zero: the convection law
h ∝ v^0.89 is one, smooth and differentiable at v = 0). That covers
pysindy's ``PolynomialLibrary`` and ``FourierLibrary``, their sums (``+``,
``ConcatLibrary``), products (``*``, ``TensoredLibrary``) and
``GeneralizedLibrary`` with ``inputs_per_library``, plus the physics library's
product features. :func:`spec_of` translates a fitted pysindy library and then
*checks* the translation against ``library.transform`` on probe data, so a
library it cannot express (a ``CustomLibrary`` of arbitrary functions) is
reported as such instead of being exported wrongly.

Why written here: a surrogate must be evaluable without pysindy (it loads from
JSON) and as a CasADi expression (for the controllers); pysindy has neither.

Examples
--------
>>> import numpy as np, pysindy as ps
>>> from sindyc_ev.identification.features import spec_of
>>> q = np.random.default_rng(0).normal(size=(50, 2))
>>> lib = (ps.PolynomialLibrary(degree=2) + ps.FourierLibrary(n_frequencies=1)).fit(q)
>>> spec = spec_of(lib, 2)
>>> spec.n_features, bool(np.allclose(spec.evaluate(q), lib.transform(q)))
(10, True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FeatureSpec", "ExpressionFeature", "spec_of", "product_spec", "feature_gains", "as_features"]


@dataclass(frozen=True, eq=False)
class FeatureSpec:
    """Closed form of a library's features (see the module docstring).

    Attributes
    ----------
    powers : ndarray of int, shape (n_features, n_variables)
    offsets : ndarray of float, shape (n_features, n_variables)
    sin_freq, cos_freq : ndarray of int, shape (n_features, n_variables)
        Frequency of a sine / cosine factor of variable j (0: none).
    smooth_exp, smooth_width : ndarray of float, shape (n_features, n_variables), optional
        Exponent ``a`` (0: none) and width ``w > 0`` of a smooth real-power factor
        ``((q_j + o)² + w²)^(a/2)``. Default: none.
    gains : ndarray of float, shape (n_features,), optional
        A constant factor of each feature (default 1): the column scale that brings a feature of
        large or small magnitude to unit size before the sparse regression, so that a threshold
        never drops it for its unit (:func:`feature_gains`).
    expressions : tuple of (int, Expr), optional
        Feature rows that also have an expression factor ``expr(x)`` of the *physical* variables
        (:mod:`.expressions`: ``sqrt(h1_v)``, ``exp(-x/2)``, a user's smath function),
        ``x_j = q_j · expr_scales[j] + expr_centers[j]``, variables named ``expr_names``.
    expr_names : tuple of str, optional
    expr_centers, expr_scales : ndarray of float, shape (n_variables,), optional
    """

    powers: np.ndarray
    offsets: np.ndarray
    sin_freq: np.ndarray
    cos_freq: np.ndarray
    smooth_exp: np.ndarray | None = None
    smooth_width: np.ndarray | None = None
    gains: np.ndarray | None = None
    expressions: tuple = ()
    expr_names: tuple = ()
    expr_centers: np.ndarray | None = None
    expr_scales: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("smooth_exp", "smooth_width"):
            value = getattr(self, name)
            object.__setattr__(
                self, name, np.zeros(np.shape(self.powers)) if value is None else np.asarray(value, dtype=float)
            )
        n_rows = np.shape(self.powers)[0]
        object.__setattr__(
            self, "gains", np.ones(n_rows) if self.gains is None else np.asarray(self.gains, dtype=float).reshape(-1)
        )
        object.__setattr__(self, "expressions", tuple((int(k), e) for k, e in self.expressions))
        object.__setattr__(self, "expr_names", tuple(self.expr_names))
        n_vars = np.shape(self.powers)[1] if len(np.shape(self.powers)) == 2 else 0
        for name, default in (("expr_centers", 0.0), ("expr_scales", 1.0)):
            value = getattr(self, name)
            object.__setattr__(
                self, name, np.full(n_vars, default) if value is None else np.asarray(value, dtype=float).reshape(-1)
            )

    @property
    def has_gains(self) -> bool:
        """Some feature has a column scale other than 1."""
        assert self.gains is not None
        return bool(np.any(self.gains != 1.0))

    @classmethod
    def polynomial(cls, powers, offsets=None) -> FeatureSpec:
        p = np.asarray(powers, dtype=int).reshape(len(powers), -1) if len(powers) else np.zeros((0, 0), int)
        zero = np.zeros(p.shape, dtype=int)
        off = np.zeros(p.shape) if offsets is None else np.asarray(offsets, dtype=float)
        return cls(p, off, zero, zero.copy())

    @property
    def n_features(self) -> int:
        return int(self.powers.shape[0])

    @property
    def n_variables(self) -> int:
        return int(self.powers.shape[1])

    @property
    def is_polynomial(self) -> bool:
        """No trigonometric, real-power or expression factor."""
        return not (np.any(self.sin_freq) or np.any(self.cos_freq) or self.has_smooth or self.expressions)

    @property
    def has_smooth(self) -> bool:
        """Some feature has a smooth real-power factor."""
        return bool(np.any(self.smooth_exp))

    @property
    def is_linear(self) -> bool:
        """Polynomial of total degree ≤ 1."""
        return self.is_polynomial and bool(np.all(self.powers.sum(axis=1) <= 1))

    def check(self) -> None:
        assert self.smooth_exp is not None and self.smooth_width is not None  # (__post_init__ fills them)
        shape = self.powers.shape
        for name in ("offsets", "sin_freq", "cos_freq", "smooth_exp", "smooth_width"):
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have the shape of powers {shape}, got {getattr(self, name).shape}")
        if np.any(self.powers < 0) or np.any(self.sin_freq < 0) or np.any(self.cos_freq < 0):
            raise ValueError("powers and frequencies must be >= 0")
        if not np.all(np.isfinite(self.offsets)):
            raise ValueError("offsets contain NaN or inf")
        if not (np.all(np.isfinite(self.smooth_exp)) and np.all(np.isfinite(self.smooth_width))):
            raise ValueError("smooth exponents or widths contain NaN or inf")
        if np.any((self.smooth_exp != 0) & ~(self.smooth_width > 0)):
            raise ValueError("every smooth real-power factor needs a width > 0")
        assert self.gains is not None and self.expr_centers is not None and self.expr_scales is not None
        if self.gains.shape != (shape[0],) or not np.all(np.isfinite(self.gains)) or np.any(self.gains <= 0):
            raise ValueError(f"feature gains must be {shape[0]} finite numbers > 0")
        if self.expressions:
            if len(self.expr_names) != shape[1]:
                raise ValueError(f"expression variables must name the {shape[1]} variables, got {self.expr_names}")
            for name, a in (("centers", self.expr_centers), ("scales", self.expr_scales)):
                if a.shape != (shape[1],) or not np.all(np.isfinite(a)):
                    raise ValueError(f"expression {name} must be {shape[1]} finite numbers")
            if np.any(self.expr_scales <= 0):
                raise ValueError("expression scales must be > 0")
            for k, e in self.expressions:
                if not 0 <= k < shape[0]:
                    raise ValueError(f"expression row {k} is not a feature (0 .. {shape[0] - 1})")
                unknown = sorted(e.variables() - set(self.expr_names))
                if unknown:
                    raise ValueError(f"expression {e.text()!r} names {unknown[0]!r}, not a library variable")

    # -- algebra ---------------------------------------------------------------------------
    def remap(self, columns, n_total: int) -> FeatureSpec:
        """The same features over ``n_total`` variables, variable ``k`` of this spec being ``columns[k]``."""
        if self.expressions:
            raise ValueError("internal: a spec with expression features is not remapped")
        out = []
        for a in self._arrays():
            full = np.zeros((a.shape[0], n_total), dtype=a.dtype)
            full[:, list(columns)] = a
            out.append(full)
        return FeatureSpec._of(out, gains=self.gains)

    def _arrays(self):
        return (self.powers, self.offsets, self.sin_freq, self.cos_freq, self.smooth_exp, self.smooth_width)

    @staticmethod
    def _of(arrays, **extra: Any) -> FeatureSpec:
        """A spec of the six factor arrays (in the order of :meth:`_arrays`) and the other fields."""
        p, o, s, c, a, w = arrays
        return FeatureSpec(p, o, s, c, a, w, **extra)

    @staticmethod
    def concat(specs) -> FeatureSpec:
        specs = list(specs)
        expressions, start, named = [], 0, None
        for s in specs:
            expressions += [(start + k, e) for k, e in s.expressions]
            start += s.n_features
            if s.expressions:
                if named is not None and named.expr_names != s.expr_names:
                    raise ValueError("internal: expression features over different variables")
                named = s
        extra: dict[str, Any] = {}
        if named is not None:
            extra = dict(expr_names=named.expr_names, expr_centers=named.expr_centers, expr_scales=named.expr_scales)
        return FeatureSpec._of(
            [np.vstack(parts) for parts in zip(*(s._arrays() for s in specs))],
            gains=np.concatenate([s.gains for s in specs]),
            expressions=tuple(expressions),
            **extra,
        )

    def tensor(self, other: FeatureSpec) -> FeatureSpec | None:
        """Products of every feature of ``self`` (outer index) with every one of ``other``."""
        if self.expressions or other.expressions:
            return None
        assert self.smooth_exp is not None and self.smooth_width is not None  # (__post_init__ fills them)
        assert other.smooth_exp is not None and other.smooth_width is not None
        i, j = np.divmod(np.arange(self.n_features * other.n_features), other.n_features)
        p = self.powers[i] + other.powers[j]
        both_p = (self.powers[i] > 0) & (other.powers[j] > 0)
        if np.any(both_p & (self.offsets[i] != other.offsets[j])):
            return None
        off = np.where(self.powers[i] > 0, self.offsets[i], other.offsets[j])
        s_a, s_b = self.sin_freq[i], other.sin_freq[j]
        c_a, c_b = self.cos_freq[i], other.cos_freq[j]
        if np.any((s_a > 0) & (s_b > 0)) or np.any((c_a > 0) & (c_b > 0)):
            return None  # sin·sin of one variable: not a single factor
        e_a, e_b = self.smooth_exp[i], other.smooth_exp[j]
        if np.any((e_a != 0) & (e_b != 0)):
            return None
        return FeatureSpec(
            p,
            off,
            s_a + s_b,
            c_a + c_b,
            e_a + e_b,
            np.where(e_a != 0, self.smooth_width[i], other.smooth_width[j]),
            gains=np.asarray(self.gains)[i] * np.asarray(other.gains)[j],
        )

    # -- evaluation ------------------------------------------------------------------------
    def _prepared(self):
        """Per-spec constants of :meth:`evaluate` (computed once)."""
        plan = self.__dict__.get("_plan")
        if plan is None:
            degree = int(self.powers.max()) if self.powers.size else 0
            offset_rows = [
                (
                    k,
                    [
                        (int(j), int(self.powers[k, j]), float(self.offsets[k, j]))
                        for j in np.flatnonzero(self.powers[k])
                    ],
                )
                for k in np.flatnonzero(np.any(self.offsets != 0, axis=1))
            ]
            trig_rows = [
                (
                    k,
                    [(int(j), int(self.sin_freq[k, j])) for j in np.flatnonzero(self.sin_freq[k])],
                    [(int(j), int(self.cos_freq[k, j])) for j in np.flatnonzero(self.cos_freq[k])],
                )
                for k in np.flatnonzero(np.any(self.sin_freq, axis=1) | np.any(self.cos_freq, axis=1))
            ]
            smooth_rows = [
                (
                    k,
                    [
                        (
                            int(j),
                            float(self.offsets[k, j]),
                            float(self.smooth_exp[k, j]),
                            float(self.smooth_width[k, j]),
                        )
                        for j in np.flatnonzero(self.smooth_exp[k])
                    ],
                )
                for k in np.flatnonzero(np.any(self.smooth_exp, axis=1))
            ]
            plan = (degree, np.arange(self.n_variables)[None, :], offset_rows, trig_rows, smooth_rows)
            object.__setattr__(self, "_plan", plan)
        return plan

    def evaluate(self, q, raw=None) -> np.ndarray:
        """Features of ``q`` (shape (..., n_variables)) as an array (..., n_features).

        ``raw``: the physical variables ``q`` scales (``q · expr_scales + expr_centers``, same shape), which the
        expression features then read instead of that product: a level at a square root's zero stays zero
        rather than a rounding below it (NaN).
        """
        q = np.asarray(q, dtype=float)
        lead = q.shape[:-1]
        q2 = q.reshape(-1, q.shape[-1])
        degree, cols, offset_rows, trig_rows, smooth_rows = self._prepared()
        # table[d, n, j] = q[n, j] ** d
        table = np.empty((degree + 1,) + q2.shape)
        table[0] = 1.0
        if degree:
            table[1] = q2
        for d in range(2, degree + 1):
            np.multiply(table[d - 1], q2, out=table[d])
        feats = np.prod(table[self.powers, :, cols], axis=1)  # (n_features, n)
        for k, terms in offset_rows:
            term = np.ones(q2.shape[0])
            for j, p, o in terms:
                term = term * (q2[:, j] + o) ** p
            feats[k] = term
        for k, sins, coss in trig_rows:
            term = feats[k]
            for j, f in sins:
                term = term * np.sin(f * q2[:, j])
            for j, f in coss:
                term = term * np.cos(f * q2[:, j])
            feats[k] = term
        for k, terms in smooth_rows:
            term = feats[k]
            for j, o, a, w in terms:
                term = term * ((q2[:, j] + o) ** 2 + w * w) ** (0.5 * a)
            feats[k] = term
        if self.expressions:
            if raw is None:
                env = self._raw(q2[:, j] for j in range(self.n_variables))
            else:
                r2 = np.asarray(raw, dtype=float).reshape(q2.shape)
                env = {n: r2[:, j] for j, n in enumerate(self.expr_names)}
            for k, e in self.expressions:
                feats[k] = feats[k] * e.evaluate(env)
        if self.has_gains:
            feats = feats * np.asarray(self.gains)[:, None]
        return feats.T.reshape(lead + (self.n_features,))

    def _raw(self, columns) -> dict:
        """``{name: physical value}`` of the scaled variables ``columns`` (numpy or CasADi)."""
        assert self.expr_centers is not None and self.expr_scales is not None
        return {
            n: c * float(self.expr_scales[j]) + float(self.expr_centers[j])
            for j, (n, c) in enumerate(zip(self.expr_names, columns))
        }

    def casadi(self, q, raw=None):
        """Features of the CasADi column ``q`` as a column vector (``raw``: as :meth:`evaluate`'s)."""
        import casadi as ca

        feats = []
        for k in range(self.n_features):
            term = ca.SX(1.0)
            for j in np.flatnonzero(self.powers[k]):
                term = term * (q[int(j)] + float(self.offsets[k, j])) ** int(self.powers[k, j])
            for j in np.flatnonzero(self.sin_freq[k]):
                term = term * ca.sin(int(self.sin_freq[k, j]) * q[int(j)])
            for j in np.flatnonzero(self.cos_freq[k]):
                term = term * ca.cos(int(self.cos_freq[k, j]) * q[int(j)])
            for j in np.flatnonzero(self.smooth_exp[k]):
                z = q[int(j)] + float(self.offsets[k, j])
                term = term * (z * z + float(self.smooth_width[k, j]) ** 2) ** (0.5 * float(self.smooth_exp[k, j]))
            feats.append(term)
        if self.expressions:
            if raw is None:
                env = self._raw(q[j] for j in range(self.n_variables))
            else:
                env = {n: raw[j] for j, n in enumerate(self.expr_names)}
            for k, e in self.expressions:
                feats[k] = feats[k] * e.evaluate(env)
        assert self.gains is not None
        for k in np.flatnonzero(self.gains != 1.0):
            feats[k] = feats[k] * float(self.gains[k])
        return ca.vertcat(*feats)

    # -- JSON ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        assert self.smooth_exp is not None and self.smooth_width is not None  # (__post_init__ fills them)
        out = {"powers": self.powers.tolist(), "offsets": self.offsets.tolist()}
        if np.any(self.sin_freq) or np.any(self.cos_freq):
            out["sin_frequencies"] = self.sin_freq.tolist()
            out["cos_frequencies"] = self.cos_freq.tolist()
        if self.has_smooth:
            out["smooth_exponents"] = self.smooth_exp.tolist()
            out["smooth_widths"] = self.smooth_width.tolist()
        assert self.gains is not None and self.expr_centers is not None and self.expr_scales is not None
        if self.has_gains:
            out["feature_gains"] = self.gains.tolist()
        if self.expressions:
            out["expression_features"] = {
                "rows": [k for k, _ in self.expressions],
                "expressions": [e.text() for _, e in self.expressions],
                "variables": list(self.expr_names),
                "centers": self.expr_centers.tolist(),
                "scales": self.expr_scales.tolist(),
                "form": "feature rows[i] is multiplied by expressions[i] of the physical variables "
                "x_j = q_j * scales[j] + centers[j] (the grammar of sindyc_ev.identification.expressions, "
                "parsed, never executed)",
            }
        return out

    @classmethod
    def from_dict(cls, data: dict, n_variables: int) -> FeatureSpec:
        powers = np.asarray(data["powers"], dtype=int).reshape(-1, n_variables)
        off = data.get("offsets")
        offsets = np.zeros(powers.shape) if off is None else np.asarray(off, dtype=float).reshape(powers.shape)
        s = data.get("sin_frequencies")
        c = data.get("cos_frequencies")
        zero = np.zeros(powers.shape, dtype=int)
        a, w = data.get("smooth_exponents"), data.get("smooth_widths")
        if (a is None) != (w is None):
            raise ValueError("smooth_exponents and smooth_widths must be given together")
        gains = data.get("feature_gains")
        if gains is not None and (
            not isinstance(gains, list) or len(gains) != powers.shape[0] or not all(_is_number(g) for g in gains)
        ):
            raise ValueError(f"feature_gains must be a list of {powers.shape[0]} numbers")
        spec = cls(
            powers,
            offsets,
            zero if s is None else np.asarray(s, dtype=int).reshape(powers.shape),
            zero.copy() if c is None else np.asarray(c, dtype=int).reshape(powers.shape),
            None if a is None else np.asarray(a, dtype=float).reshape(powers.shape),
            None if w is None else np.asarray(w, dtype=float).reshape(powers.shape),
            gains=None if gains is None else np.asarray(gains, dtype=float),
            **_expressions_from_dict(data.get("expression_features"), n_variables),
        )
        spec.check()
        return spec


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and bool(np.isfinite(x))


def _expressions_from_dict(block, n_variables: int) -> dict[str, Any]:
    """The expression fields of a spec from a file's ``expression_features`` (parsed, never run)."""
    if block is None:
        return {}
    from sindyc_ev.identification.expressions import ExpressionError, parse

    if not isinstance(block, dict):
        raise ValueError("expression_features must be an object")
    rows: Any = block.get("rows")
    texts: Any = block.get("expressions")
    names: Any = block.get("variables")
    ok = (
        isinstance(rows, list)
        and isinstance(texts, list)
        and isinstance(names, list)
        and len(rows) == len(texts)
        and all(isinstance(r, int) and not isinstance(r, bool) for r in rows)
        and all(isinstance(t, str) for t in texts)
        and all(isinstance(n, str) for n in names)
    )
    if not ok:
        raise ValueError("expression_features needs rows (integers), expressions (texts) and variables (names)")
    for key in ("centers", "scales"):
        v = block.get(key)
        if not isinstance(v, list) or len(v) != n_variables or not all(_is_number(x) for x in v):
            raise ValueError(f"expression_features.{key} must be a list of {n_variables} finite numbers")
    trees = []
    for i, t in enumerate(texts):
        try:
            trees.append(parse(t, names, label="expression feature"))
        except ExpressionError as exc:
            raise ValueError(f"expression_features.expressions[{i}]: {exc.reason or exc}") from None
    return dict(
        expressions=tuple(zip(rows, trees)),
        expr_names=tuple(names),
        expr_centers=np.asarray(block["centers"], dtype=float),
        expr_scales=np.asarray(block["scales"], dtype=float),
    )


@dataclass(frozen=True, eq=False)
class ExpressionFeature:
    """A library feature written as an expression of named states and inputs (physical units).

    Parameters
    ----------
    expression : str or callable
        Text in the grammar of :mod:`.expressions` (``"sqrt(h1_v)"``, ``"h1_v*u_v"``,
        ``"exp(-x/2)"``), or a function ``f(v)`` of a mapping name -> value written with
        :mod:`sindyc_ev.smath` (``lambda v: sm.smooth_sqrt(v["h1_v"], 0.01)``), traced once with
        CasADi symbols into the same closed form (:func:`.expressions.from_function`).
    name : str, optional
        Feature name in equations and reports (default: the expression's text).

    A system declares it among :attr:`~sindyc_ev.system.FitHints.product_features` (a plain string
    there is read as one); ``--features`` on the command line adds them. Its value is scaled to unit
    RMS over the training data before the regression (:func:`feature_gains`), and it is exported,
    simulated by NMPC and linearised by LTV-QP in closed form.

    Examples
    --------
    >>> f = ExpressionFeature("sqrt(h1_v)*u_v")
    >>> f.variables, f.label
    (('h1_v', 'u_v'), 'sqrt(h1_v)*u_v')
    """

    expression: object
    name: str | None = None

    def __post_init__(self) -> None:
        from sindyc_ev.identification.expressions import Expr, ExpressionError, parse

        e = self.expression
        if isinstance(e, str):
            tree = parse(e, label=f"feature {self.name!r}" if self.name else "feature")
        elif isinstance(e, Expr):
            tree = e
        elif callable(e):
            tree = None
        else:
            raise ExpressionError(
                f"ExpressionFeature needs a text such as 'sqrt(h1_v)' or a function of the variables, got {e!r}"
            )
        if self.name is not None and (not isinstance(self.name, str) or not self.name.strip()):
            raise ExpressionError(f"ExpressionFeature name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "_tree", tree)

    @property
    def tree(self):
        """The expression tree (``None`` for a function not yet traced: :meth:`resolved`)."""
        return self.__dict__["_tree"]

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        if isinstance(self.expression, str):
            return self.expression.strip()
        return self.tree.text() if self.tree is not None else getattr(self.expression, "__name__", "feature")

    @property
    def variables(self) -> tuple[str, ...]:
        if self.tree is None:
            raise ValueError(f"feature {self.label!r}: a function; trace it first (resolved(names))")
        return tuple(sorted(self.tree.variables()))

    def resolved(self, names) -> ExpressionFeature:
        """The feature with its tree over ``names``; refuses (with the reason) one that has no closed form
        or names a variable that is not in ``names``."""
        from sindyc_ev.identification.expressions import check_names, from_function

        label = f"feature {self.label!r}"
        if self.tree is None:
            return ExpressionFeature(
                from_function(self.expression, list(names), label=label), name=self.name or self.label
            )
        check_names(self.tree, list(names), self.label, label="feature")
        return self


def as_features(features) -> tuple:
    """``features`` with each plain string read by :func:`feature_of_text`."""
    return tuple(feature_of_text(f) if isinstance(f, str) else f for f in features)


def feature_of_text(text: str):
    """The toolkit's feature object for ``text``: a product of integer powers of names (``"h1_v*u_v"``,
    ``"x^2*u"``) is a :class:`~sindyc_ev.system.ProductFeature` of the uncentred variables (expanded into
    physical monomials in the equations); anything else an :class:`ExpressionFeature`.

    >>> feature_of_text("h1_v*u_v^2")
    ProductFeature(name='h1_v*u_v^2', powers=(('h1_v', 1), ('u_v', 2)), uncentred=('h1_v', 'u_v'), smooth=())
    >>> feature_of_text("sqrt(h1_v)").label
    'sqrt(h1_v)'
    """
    from sindyc_ev.system import ProductFeature

    feat = ExpressionFeature(text)
    powers = _monomial(feat.tree)
    if powers is None:
        return feat
    names = tuple(sorted(powers))
    return ProductFeature(text.strip(), tuple((n, powers[n]) for n in names), uncentred=names)


def _monomial(tree) -> dict | None:
    """``{name: power}`` if ``tree`` is a product of positive integer powers of names, else None."""
    from sindyc_ev.identification.expressions import Bin, Num, Var

    if isinstance(tree, Var):
        return {tree.name: 1}
    if isinstance(tree, Bin) and tree.op == "^" and isinstance(tree.left, Var) and isinstance(tree.right, Num):
        p = tree.right.value
        return {tree.left.name: int(p)} if float(p).is_integer() and 1 <= p <= 8 else None
    if isinstance(tree, Bin) and tree.op == "*":
        a, b = _monomial(tree.left), _monomial(tree.right)
        if a is None or b is None:
            return None
        out = dict(a)
        for k, v in b.items():
            out[k] = out.get(k, 0) + v
        return out
    return None


def feature_label(feat) -> str:
    """The name of a product or expression feature."""
    return feat.label if isinstance(feat, ExpressionFeature) else feat.name


def product_spec(features, variables, centers=None, scales=None, gains=None) -> tuple[FeatureSpec, list]:
    """The spec of :class:`~sindyc_ev.system.ProductFeature` s and :class:`ExpressionFeature` s over
    ``variables``.

    Only features whose variables are all present are kept. A variable listed as
    ``uncentred`` enters as ``x / σ`` (offset ``μ / σ`` on the centred, scaled ``q``).
    A smooth factor ``(x² + w²)^(a/2)`` of a feature gets the width ``w / σ`` in ``q``.
    An expression feature is evaluated on the physical variables ``x = q σ + μ`` (inputs: ``μ = 0``).
    ``gains`` (one per kept feature, default 1) multiply the features (:func:`feature_gains`).

    Returns
    -------
    spec : FeatureSpec
    used : list of ProductFeature or ExpressionFeature
    """
    variables = list(variables)
    used = [f for f in features if all(v in variables for v in f.variables)]
    n = len(variables)
    powers = np.zeros((len(used), n), dtype=int)
    offsets = np.zeros((len(used), n))
    smooth_exp, smooth_width = np.zeros((len(used), n)), np.zeros((len(used), n))
    expressions = []
    for k, feat in enumerate(used):
        if isinstance(feat, ExpressionFeature):
            expressions.append((k, feat.tree))
            continue
        for v, p in feat.powers:
            powers[k, variables.index(v)] = p
        for v, a, w in feat.smooth:
            j = variables.index(v)
            smooth_exp[k, j] = a
            smooth_width[k, j] = w / (1.0 if scales is None else float(scales[j]))
        for v in feat.variables:
            j = variables.index(v)
            if v in feat.uncentred and centers is not None:
                offsets[k, j] = float(centers[j] / scales[j])
    zero = np.zeros(powers.shape, dtype=int)
    extra: dict[str, Any] = {}
    if expressions:
        extra = dict(
            expressions=tuple(expressions),
            expr_names=tuple(variables),
            expr_centers=np.zeros(n) if centers is None else np.asarray(centers, dtype=float),
            expr_scales=np.ones(n) if scales is None else np.asarray(scales, dtype=float),
        )
    spec = FeatureSpec(powers, offsets, zero, zero.copy(), smooth_exp, smooth_width, gains=gains, **extra)
    return spec, used


#: A product feature whose RMS over the training data (scaled variables) lies outside this band is
#: brought to unit RMS; inside it keeps its historic column (the EV's declared features lie inside).
PRODUCT_RMS_BAND = (1e-2, 1e2)


def feature_gains(spec: FeatureSpec, used, q) -> tuple[np.ndarray, dict, list]:
    """Column scales of the features of ``spec`` (``used`` as :func:`product_spec` returned them) on the
    scaled training variables ``q``: an expression feature is brought to unit RMS, a product feature only
    when its RMS lies outside :data:`PRODUCT_RMS_BAND` — so that a feature of large (or small) magnitude
    is scaled for the sparse regression, never thresholded away for its unit.

    Returns
    -------
    gains : ndarray (n_features,)
    scaled : dict label -> {"rms": float, "gain": float}
        The features whose gain is not 1.
    zero : list of str
        Features identically zero on the training data (kept, with gain 1; reported).

    Raises
    ------
    IdentificationError
        A feature that is not finite on some training sample (named, with the sample's values).
    """
    from sindyc_ev.errors import IdentificationError

    with np.errstate(all="ignore"):
        values = spec.evaluate(q)
    gains = np.ones(spec.n_features)
    scaled, zero = {}, []
    for k, feat in enumerate(used):
        col = values[:, k]
        bad = np.flatnonzero(~np.isfinite(col))
        label = feature_label(feat)
        if bad.size:
            raise IdentificationError(
                f"feature {label!r} is not finite on {bad.size} of {col.size} training samples (first at "
                f"sample {int(bad[0])}); it cannot be fitted or exported — guard it (e.g. smooth_sqrt(x, width) "
                "for sqrt(x), a positive argument for log) or remove it"
            )
        rms = float(np.sqrt(np.mean(col * col)))
        if rms == 0.0:
            zero.append(label)
            continue
        lo, hi = PRODUCT_RMS_BAND
        if isinstance(feat, ExpressionFeature) or not lo <= rms <= hi:
            gains[k] = 1.0 / rms
            scaled[label] = {"rms": rms, "gain": gains[k]}
    return gains, scaled, zero


def _columns(lib, i: int, n_total: int) -> list[int]:
    ipl = getattr(lib, "inputs_per_library", None)
    if ipl is None:
        return list(range(n_total))
    return list(dict.fromkeys(ipl[i]))


def _raw_spec(lib, n_vars: int):
    """Spec of a fitted pysindy library over ``n_vars`` inputs, or None if not expressible."""
    import pysindy as ps

    if isinstance(lib, ps.PolynomialLibrary):
        return FeatureSpec.polynomial(np.asarray(lib.powers_, dtype=int).reshape(-1, n_vars))
    if isinstance(lib, ps.FourierLibrary):
        rows_s, rows_c = [], []
        for i in range(lib.n_frequencies):
            for j in range(n_vars):
                for kind in ("sin", "cos"):
                    if (kind == "sin" and lib.include_sin) or (kind == "cos" and lib.include_cos):
                        s, c = np.zeros(n_vars, int), np.zeros(n_vars, int)
                        (s if kind == "sin" else c)[j] = i + 1
                        rows_s.append(s)
                        rows_c.append(c)
        n = len(rows_s)
        return FeatureSpec(
            np.zeros((n, n_vars), int),
            np.zeros((n, n_vars)),
            np.array(rows_s).reshape(n, n_vars),
            np.array(rows_c).reshape(n, n_vars),
        )
    if isinstance(lib, ps.GeneralizedLibrary):
        parts = []
        n_base = len(lib.inputs_per_library)
        for i, sub in enumerate(lib.libraries_full_):
            if i < n_base:
                if i in lib.exclude_libraries:
                    continue
                cols = _columns(lib, i, n_vars)
                s = _raw_spec(sub, len(cols))
                if s is None:
                    return None
                parts.append(s.remap(cols, n_vars))
            else:
                s = _raw_spec(sub, n_vars)
                if s is None:
                    return None
                parts.append(s)
        return FeatureSpec.concat(parts)
    if isinstance(lib, ps.TensoredLibrary):
        spec = None
        for i, sub in enumerate(lib.libraries):
            cols = _columns(lib, i, n_vars)
            s = _raw_spec(sub, len(cols))
            if s is None:
                return None
            s = s.remap(cols, n_vars)
            spec = s if spec is None else spec.tensor(s)
            if spec is None:
                return None
        return spec
    if isinstance(lib, ps.ConcatLibrary):
        parts = [_raw_spec(sub, n_vars) for sub in lib.libraries]
        return None if any(p is None for p in parts) else FeatureSpec.concat(parts)
    return None


def spec_of(lib, n_variables: int, *, probe: np.ndarray | None = None) -> FeatureSpec | None:
    """The closed form of a *fitted* pysindy library, checked against ``lib.transform``.

    Returns ``None`` when the library (or a part of it) has no closed form here,
    or when the translation does not reproduce ``transform`` to 1e-9 on probe data.
    """
    try:
        spec = _raw_spec(lib, n_variables)
    except (AttributeError, TypeError, ValueError):
        return None
    if spec is None:
        return None
    q = probe if probe is not None else np.random.default_rng(12345).uniform(-1.5, 1.5, (40, n_variables))
    try:
        ref = np.asarray(lib.transform(q), dtype=float)
    except Exception:  # noqa: BLE001 - any failure means "not verifiable"
        return None
    got = spec.evaluate(q)
    if ref.shape != got.shape or not np.allclose(got, ref, rtol=1e-9, atol=1e-12):
        return None
    return spec
