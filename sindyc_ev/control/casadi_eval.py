"""CasADi functions evaluated with little overhead: compiled to machine code or not, on bound arrays.

A call of a CasADi function with numpy arguments converts every argument and result, which
dominates for small functions (timings in ``docs/control.md``); the per-step functions of the LTV-QP (the
linearisation of the prediction model, the condensing) are evaluated instead on preallocated
arrays bound once (:class:`BufferedCall`), and optionally compiled (:func:`casadi_function`). Compiled
functions — these, and the NMPC's NLP functions (:func:`compiled_nlpsol`) — are built once and kept on disk
(:mod:`sindyc_ev.codegen`).

Examples
--------
>>> import casadi as ca, numpy as np
>>> from sindyc_ev.control.casadi_eval import BufferedCall
>>> x = ca.SX.sym("x", 2)
>>> f = ca.Function("f", [x], [2 * x])
>>> a, r = np.array([1.0, 2.0]), np.zeros(2)
>>> call = BufferedCall(f, [a], [r])
>>> call(); r
array([2., 4.])
>>> a[0] = 5.0; call(); r
array([10.,  4.])
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca

from sindyc_ev import codegen as _codegen
from sindyc_ev.codegen import NLP_CFLAGS, codegen_cache_dir  # noqa: F401 - re-exported
from sindyc_ev.errors import ControllerError

__all__ = [
    "BufferedCall",
    "casadi_function",
    "compiled_nlpsol",
    "compiled_function",
    "compiled_library",
]  # (codegen_cache_dir and NLP_CFLAGS are sindyc_ev.codegen's, importable here as before)


class BufferedCall(_codegen.BufferedCall):
    """:class:`sindyc_ev.codegen.BufferedCall` for a controller's per-step functions: a failed evaluation or a
    wrong array raises :class:`~sindyc_ev.errors.ControllerError`."""

    error = ControllerError
    who = "MPCSettings(jit=True)"


def casadi_function(name: str, inputs, outputs, jit: bool = False):
    """``casadi.Function(name, inputs, outputs)``, compiled to machine code if ``jit``: once, and kept on disk
    (:func:`compiled_function`: the system's C compiler, :data:`~sindyc_ev.codegen.NLP_CFLAGS`, under a hash
    of the code), so a later setup of the same controller loads it without compiling and the compiled
    function rounds as the interpreted one does."""
    f = ca.Function(name, inputs, outputs)
    return compiled_function(f) if jit else f


def compiled_nlpsol(name: str, plugin: str, interpreted, opts: dict, cache_dir: Path | None = None):
    """:func:`sindyc_ev.codegen.compiled_nlpsol` for a controller (failures raise :class:`ControllerError`)."""
    return _codegen.compiled_nlpsol(
        name, plugin, interpreted, opts, cache_dir, error=ControllerError, who=BufferedCall.who
    )


def compiled_function(f, cache_dir: Path | None = None):
    """CasADi function ``f`` compiled to machine code and cached (:mod:`sindyc_ev.codegen`), as ``casadi.external``."""
    return _codegen.compiled_function(f, cache_dir, error=ControllerError, who=BufferedCall.who)


def compiled_library(functions, cache_dir: Path | None = None) -> Path:
    """:func:`sindyc_ev.codegen.compiled_library` for a controller (failures raise :class:`ControllerError`)."""
    return _codegen.compiled_library(functions, cache_dir, error=ControllerError, who=BufferedCall.who)
