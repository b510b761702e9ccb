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
import numpy as np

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


class BufferedCall:
    """A CasADi function evaluated on preallocated numpy arrays (``Function.buffer``).

    The arrays are C-contiguous float64 holding each dense argument's entries in CasADi's
    column-major order; they are bound once, so a call converts nothing and allocates nothing.
    Where the installed CasADi has no buffer interface, a plain call copies into the arrays. The evaluation's
    return code is read after each call, unless the function cannot fail (:func:`~sindyc_ev.codegen.cannot_fail`:
    an SX function of arithmetic only, compiled or not); reading it costs as much as evaluating a small function.
    """

    def __init__(self, f, inputs, outputs):
        self.f, self.inputs, self.outputs = f, list(inputs), list(outputs)
        for i, a in enumerate(self.inputs):
            _check_buffer(a, f.nnz_in(i), f"input {i} of {f.name()}")
        for i, a in enumerate(self.outputs):
            _check_buffer(a, f.nnz_out(i), f"output {i} of {f.name()}")
        self._buf = self._eval = None
        self._check = not _codegen.cannot_fail(f)
        if hasattr(f, "buffer"):
            self._buf, self._eval = f.buffer()
            for i, a in enumerate(self.inputs):
                self._buf.set_arg(i, memoryview(a.reshape(-1)))
            for i, a in enumerate(self.outputs):
                self._buf.set_res(i, memoryview(a.reshape(-1)))

    def rebind(self, i: int, a) -> None:
        """Bind input ``i`` to array ``a`` instead (the same checks as at construction)."""
        _check_buffer(a, self.f.nnz_in(i), f"input {i} of {self.f.name()}")
        self.inputs[i] = a
        if self._buf is not None:
            self._buf.set_arg(i, memoryview(a.reshape(-1)))

    def compiled(self) -> BufferedCall:
        """The same call, its function compiled (:func:`compiled_function`), on the arrays bound now."""
        return BufferedCall(compiled_function(self.f), self.inputs, self.outputs)

    def __call__(self) -> None:
        if self._eval is not None:
            self._eval()
            if self._check and self._buf.ret() != 0:
                raise ControllerError(f"evaluating {self.f.name()} failed (return code {self._buf.ret()})")
            return
        args = [a.reshape(-1).reshape(self.f.size_in(i), order="F") for i, a in enumerate(self.inputs)]
        res = self.f.call(args)
        for a, r in zip(self.outputs, res):
            a.reshape(-1)[:] = np.asarray(r.full()).ravel(order="F")


def casadi_function(name: str, inputs, outputs, jit: bool = False):
    """``casadi.Function(name, inputs, outputs)``, compiled to machine code if ``jit``: once, and kept on disk
    (:func:`compiled_function`: the system's C compiler, :data:`~sindyc_ev.codegen.NLP_CFLAGS`, under a hash
    of the code), so a later setup of the same controller loads it without compiling and the compiled
    function rounds as the interpreted one does."""
    f = ca.Function(name, inputs, outputs)
    return compiled_function(f) if jit else f


def compiled_nlpsol(name: str, plugin: str, interpreted, opts: dict, cache_dir: Path | None = None):
    """:func:`sindyc_ev.codegen.compiled_nlpsol` for a controller (failures raise :class:`ControllerError`)."""
    return _codegen.compiled_nlpsol(name, plugin, interpreted, opts, cache_dir, error=ControllerError, who=_WHO)


def compiled_function(f, cache_dir: Path | None = None):
    """CasADi function ``f`` compiled to machine code and cached (:mod:`sindyc_ev.codegen`), as ``casadi.external``."""
    return _codegen.compiled_function(f, cache_dir, error=ControllerError, who=_WHO)


def compiled_library(functions, cache_dir: Path | None = None) -> Path:
    """:func:`sindyc_ev.codegen.compiled_library` for a controller (failures raise :class:`ControllerError`)."""
    return _codegen.compiled_library(functions, cache_dir, error=ControllerError, who=_WHO)


_WHO = "MPCSettings(jit=True)"


def _check_buffer(a, nnz: int, what: str) -> None:
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.size == nnz):
        raise ControllerError(f"{what}: needs a C-contiguous float64 array of {nnz} entries")
