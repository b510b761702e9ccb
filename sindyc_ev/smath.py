"""Elementary functions for right-hand sides written once, for numpy and CasADi.

Each function looks at its arguments: if any of them is a CasADi symbol or
matrix (``SX``, ``MX``, ``DM``) it calls CasADi's function, otherwise numpy's,
so a model written as ``sm.sin(x[0])`` evaluates vectorised on arrays and
builds a CasADi expression from symbols. CasADi is imported only when a
CasADi argument is seen, so numeric use needs only numpy.

There is no Python ``if`` on a symbol: use :func:`if_else` (``numpy.where`` /
``casadi.if_else``), :func:`fmax`, :func:`fmin`, or a smooth form.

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

__all__ = ["sin", "cos", "tan", "exp", "log", "tanh", "sinh", "cosh", "sqrt", "fabs", "fmax",
           "fmin", "if_else", "arctan", "arctan2", "is_symbolic"]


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
