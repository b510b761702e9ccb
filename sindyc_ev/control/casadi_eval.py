"""CasADi functions evaluated with little overhead: compiled to machine code or not, on bound arrays.

A call of a CasADi function with numpy arguments converts every argument and result, which
dominates for small functions (timings in ``docs/control.md``); the per-step functions of the LTV-QP (the
linearisation of the prediction model, the condensing) are evaluated instead on preallocated
arrays bound once (:class:`BufferedCall`), and optionally compiled (:func:`casadi_function`). The
NMPC's NLP functions are compiled once and kept on disk (:func:`compiled_nlpsol`).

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

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sindyc_ev.errors import ControllerError

__all__ = [
    "BufferedCall",
    "casadi_function",
    "compiled_nlpsol",
    "compiled_function",
    "compiled_library",
    "codegen_cache_dir",
    "NLP_CFLAGS",
]

#: C compiler flags of :func:`compiled_nlpsol`: no contraction into fused multiply-adds, so the compiled
#: functions round as CasADi's virtual machine does and the solver takes the same iterates.
NLP_CFLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")


class BufferedCall:
    """A CasADi function evaluated on preallocated numpy arrays (``Function.buffer``).

    The arrays are C-contiguous float64 holding each dense argument's entries in CasADi's
    column-major order; they are bound once, so a call converts nothing and allocates nothing.
    Where the installed CasADi has no buffer interface, a plain call copies into the arrays.
    """

    def __init__(self, f, inputs, outputs):
        self.f, self.inputs, self.outputs = f, list(inputs), list(outputs)
        for i, a in enumerate(self.inputs):
            _check_buffer(a, f.nnz_in(i), f"input {i} of {f.name()}")
        for i, a in enumerate(self.outputs):
            _check_buffer(a, f.nnz_out(i), f"output {i} of {f.name()}")
        self._buf = self._eval = None
        if hasattr(f, "buffer"):
            self._buf, self._eval = f.buffer()
            for i, a in enumerate(self.inputs):
                self._buf.set_arg(i, memoryview(a.reshape(-1)))
            for i, a in enumerate(self.outputs):
                self._buf.set_res(i, memoryview(a.reshape(-1)))

    def __call__(self) -> None:
        if self._eval is not None:
            self._eval()
            if self._buf.ret() != 0:
                raise ControllerError(f"evaluating {self.f.name()} failed (return code {self._buf.ret()})")
            return
        args = [a.reshape(-1).reshape(self.f.size_in(i), order="F") for i, a in enumerate(self.inputs)]
        res = self.f.call(args)
        for a, r in zip(self.outputs, res):
            a.reshape(-1)[:] = np.asarray(r.full()).ravel(order="F")


def casadi_function(name: str, inputs, outputs, jit: bool = False):
    """``casadi.Function(name, inputs, outputs)``, compiled to machine code if ``jit`` (CasADi's JIT
    through the system's C compiler, ``-O2``, files in the temporary directory, removed after)."""
    if not jit:
        return ca.Function(name, inputs, outputs)
    import tempfile

    opts: dict[str, Any] = {
        "jit": True,
        "compiler": "shell",
        "jit_cleanup": True,
        "jit_options": {"flags": ["-O2"], "directory": tempfile.gettempdir()},
    }
    try:
        return ca.Function(name, inputs, outputs, opts)
    except RuntimeError as exc:
        raise ControllerError(
            f"MPCSettings(jit=True): compiling {name} failed — is a C compiler installed? ({str(exc).splitlines()[-1]})"
        ) from None


def codegen_cache_dir() -> Path:
    """Where compiled NLP functions are kept: ``$SINDYC_EV_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/sindyc_ev/codegen`` (``~/.cache/sindyc_ev/codegen``)."""
    env = os.environ.get("SINDYC_EV_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sindyc_ev" / "codegen"


def compiled_nlpsol(name: str, plugin: str, interpreted, opts: dict, cache_dir: Path | None = None):
    """``casadi.nlpsol(name, plugin, ...)`` on the NLP functions of ``interpreted`` compiled to machine code.

    CasADi generates C code for every function the interpreted solver evaluates (objective,
    constraints, their derivatives, the Lagrangian's Hessian) and for its oracle ``nlp``, compiled
    once by :func:`compiled_library`. ``opts`` are the solver's options.
    """
    functions = [interpreted.oracle()] + [interpreted.get_function(fn) for fn in interpreted.get_function()]
    return ca.nlpsol(name, plugin, str(compiled_library(functions, cache_dir)), opts)


def compiled_function(f, cache_dir: Path | None = None):
    """CasADi function ``f`` compiled to machine code (:func:`compiled_library`), as ``casadi.external``."""
    return ca.external(f.name(), str(compiled_library([f], cache_dir)))


def compiled_library(functions, cache_dir: Path | None = None) -> Path:
    """A shared library of the C code CasADi generates for ``functions``, built once.

    The system's C compiler builds it (:data:`NLP_CFLAGS`) into ``cache_dir`` (default
    :func:`codegen_cache_dir`) under a hash of the code, the flags and CasADi's version — the
    model's expressions —, so a later setup of the same problem loads it without compiling.
    """
    cg = ca.CodeGenerator("nlp_functions.c", {"with_header": False})
    for f in functions:
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        code = Path(cg.generate(tmp + os.sep)).read_bytes()
    version = str(getattr(ca, "__version__", ""))
    key = hashlib.sha256(code + " ".join(NLP_CFLAGS).encode() + version.encode()).hexdigest()[:24]
    folder = codegen_cache_dir() if cache_dir is None else Path(cache_dir)
    lib = folder / f"nlp_{key}.so"
    if lib.exists():
        return lib
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise ControllerError("MPCSettings(jit=True): no C compiler (cc, gcc) found to compile the NLP")
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:  # built aside, then renamed: never half a file
        src, out = Path(tmp) / "nlp_functions.c", Path(tmp) / lib.name
        src.write_bytes(code)
        run = subprocess.run([cc, *NLP_CFLAGS, str(src), "-o", str(out), "-lm"], capture_output=True, text=True)
        if run.returncode != 0:
            raise ControllerError(
                f"MPCSettings(jit=True): compiling the NLP failed: {(run.stderr.strip().splitlines() or ['?'])[-1]}"
            )
        os.replace(out, lib)
    return lib


def _check_buffer(a, nnz: int, what: str) -> None:
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.size == nnz):
        raise ControllerError(f"{what}: needs a C-contiguous float64 array of {nnz} entries")
