"""Elementary functions for right-hand sides written once, for numpy and CasADi.

Each function looks at its arguments: if any of them is a CasADi symbol or
matrix (``SX``, ``MX``, ``DM``) it calls CasADi's function, otherwise numpy's,
so a model written as ``sm.sin(x[0])`` evaluates vectorised on arrays and
builds a CasADi expression from symbols. CasADi is imported only when a
CasADi argument is seen, so numeric use needs only numpy.

There is no Python ``if`` on a symbol: use :func:`if_else` (``numpy.where`` /
``casadi.if_else``), :func:`fmax`, :func:`fmin`, or a smooth form. ``sqrt`` and ``fabs`` have an
infinite or undefined derivative at 0, which a derivative-based solver meets as a NaN or an
infinity; :func:`smooth_sqrt` and :func:`smooth_abs` are their smooth guards.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev import smath as sm
>>> sm.fmax(np.array([-1.0, 2.0]), 0.0).tolist()
[0.0, 2.0]
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = ca.Function("f", [x], [sm.if_else(x > 0, sm.sqrt(x), 0.0)])
>>> float(f(4.0)), float(f(-1.0))
(2.0, 0.0)
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "sin",
    "cos",
    "tan",
    "exp",
    "log",
    "tanh",
    "sinh",
    "cosh",
    "sqrt",
    "fabs",
    "fmax",
    "fmin",
    "if_else",
    "arctan",
    "arctan2",
    "is_symbolic",
    "smooth_abs",
    "smooth_sqrt",
]


_NUMERIC = (np.ndarray, np.generic, float, int)


def is_symbolic(*args) -> bool:
    """True if any argument is a CasADi object (checked without importing CasADi)."""
    for a in args:
        if not isinstance(a, _NUMERIC) and type(a).__module__.startswith("casadi"):
            return True
    return False


def _casadi():
    import casadi

    return casadi


def _unary(np_fn, ca_name: str, doc: str):
    def fn(x):
        if is_symbolic(x):
            return getattr(_casadi(), ca_name)(x)
        return np_fn(x)

    fn.__name__ = ca_name
    fn.__doc__ = doc
    return fn


sin = _unary(np.sin, "sin", "Sine.")
cos = _unary(np.cos, "cos", "Cosine.")
tan = _unary(np.tan, "tan", "Tangent.")
exp = _unary(np.exp, "exp", "Exponential.")
log = _unary(np.log, "log", "Natural logarithm.")
tanh = _unary(np.tanh, "tanh", "Hyperbolic tangent.")
sinh = _unary(np.sinh, "sinh", "Hyperbolic sine.")
cosh = _unary(np.cosh, "cosh", "Hyperbolic cosine.")
sqrt = _unary(np.sqrt, "sqrt", "Square root.")
fabs = _unary(np.abs, "fabs", "Absolute value.")
arctan = _unary(np.arctan, "atan", "Inverse tangent.")
arctan.__name__ = "arctan"


def arctan2(y, x):
    """Four-quadrant inverse tangent of ``y / x``."""
    if is_symbolic(y, x):
        return _casadi().atan2(y, x)
    return np.arctan2(y, x)


def fmax(a, b):
    """Element-wise maximum."""
    if is_symbolic(a, b):
        return _casadi().fmax(a, b)
    return np.maximum(a, b)


def fmin(a, b):
    """Element-wise minimum."""
    if is_symbolic(a, b):
        return _casadi().fmin(a, b)
    return np.minimum(a, b)


def if_else(condition, if_true, if_false):
    """``if_true`` where ``condition`` holds, else ``if_false`` (both branches are evaluated)."""
    if is_symbolic(condition, if_true, if_false):
        return _casadi().if_else(condition, if_true, if_false)
    return np.where(condition, if_true, if_false)


def _width(width) -> float:
    if isinstance(width, bool) or not isinstance(width, (int, float)) or not np.isfinite(width) or width <= 0:
        from sindyc_ev.errors import ParameterError

        raise ParameterError(f"width must be a number > 0 (in the unit of x), got {width!r}")
    return float(width)


def smooth_abs(x, width):
    """``|x|`` rounded off below ``width``: ``sqrt(x² + width²) − width``.

    Differentiable everywhere (slope 0 and curvature ``1/width`` at 0); 0 at 0 and within
    ``width`` of ``|x|`` everywhere (``|x| − width`` for ``|x| ≫ width``).

    Examples
    --------
    >>> from sindyc_ev import smath as sm
    >>> float(sm.smooth_abs(0.0, 0.1)), round(float(sm.smooth_abs(-3.0, 0.1)), 4)
    (0.0, 2.9017)
    """
    w = _width(width)
    return sqrt(x * x + w * w) - w


def smooth_sqrt(x, width):
    """The signed square root ``sign(x)·√|x|`` with a finite slope at 0: ``x / (x² + width²)^(1/4)``.

    An orifice's outflow ``√h`` without the infinite derivative at an empty tank (and odd, so a head
    difference of either sign flows the right way): slope ``width^(-1/2)`` at 0, within 0.25 % of
    ``√x`` for ``x ≥ 10 width``.

    Examples
    --------
    >>> from sindyc_ev import smath as sm
    >>> round(float(sm.smooth_sqrt(4.0, 1e-3)), 6), float(sm.smooth_sqrt(0.0, 1e-3))
    (2.0, 0.0)
    """
    w = _width(width)
    return x / sqrt(sqrt(x * x + w * w))
