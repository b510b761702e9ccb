"""CasADi functions compiled to machine code once and kept on disk, for any layer that solves NLPs.

CasADi generates C for a function (and for every function a solver evaluates); the system's C
compiler builds it into a shared library named by a hash of the code, the flags and CasADi's
version, in :func:`codegen_cache_dir`, so a later run of the same problem loads it without
compiling. The flags keep the virtual machine's rounding (no fused multiply-adds), so a solver on
the compiled functions takes the same iterates. CasADi's own ``jit`` option compiles again in
every process and for every solver object; this module is the cache it lacks. Used by the controllers
(:mod:`sindyc_ev.control.casadi_eval`) and the simulation-error fit
(:mod:`sindyc_ev.identification.simulation_error`).

A small function called many times (a plant's step in a simulation, a controller's per-step function) is
evaluated on arrays bound once (:class:`BufferedCall`): a call with numpy arguments converts every argument and
result, which costs far more than the evaluation of such a function (the plant in :func:`~sindyc_ev.simulation.simulate`
and the closed loop, the EV models' power check, the controllers' per-step functions).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any, Self

import casadi as ca
import numpy as np

from sindyc_ev.errors import SindycEvError

__all__ = [
    "NLP_CFLAGS",
    "BufferedCall",
    "codegen_cache_dir",
    "compiled_library",
    "compiled_nlpsol",
    "compiled_function",
    "cannot_fail",
]

#: C compiler flags of the compiled functions: no contraction into fused multiply-adds, so they round
#: as CasADi's virtual machine does and a solver takes the same iterates.
NLP_CFLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")


def codegen_cache_dir() -> Path:
    """Where compiled NLP functions are kept: ``$SINDYC_EV_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/sindyc_ev/codegen`` (``~/.cache/sindyc_ev/codegen``)."""
    env = os.environ.get("SINDYC_EV_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sindyc_ev" / "codegen"


def compiled_library(
    functions, cache_dir: Path | None = None, *, error: type[Exception] = SindycEvError, who: str = "jit"
) -> Path:
    """A shared library of the C code CasADi generates for ``functions``, built once.

    The system's C compiler builds it (:data:`NLP_CFLAGS`) into ``cache_dir`` (default
    :func:`codegen_cache_dir`) under a hash of the code, the flags and CasADi's version — the
    model's expressions —, so a later setup of the same problem loads it without compiling.
    A missing compiler or a failed build raises ``error``, its message starting with ``who``.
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
        raise error(
            f"{who}: no C compiler (cc, gcc) found to compile the generated code; install one (e.g. gcc) or run"
            " without jit"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:  # built aside, then renamed: never half a file
            src, out = Path(tmp) / "nlp_functions.c", Path(tmp) / lib.name
            src.write_bytes(code)
            try:
                run = subprocess.run([cc, *NLP_CFLAGS, str(src), "-o", str(out), "-lm"], capture_output=True, text=True)
            except OSError as exc:  # the compiler found but not runnable: not the folder's fault
                raise error(f"{who}: running the C compiler {cc} failed ({exc.strerror or exc})") from None
            if run.returncode != 0:
                last = (run.stderr.strip().splitlines() or ["?"])[-1]
                raise error(f"{who}: compiling the generated code failed: {last}")
            os.replace(out, lib)
    except OSError as exc:
        raise error(
            f"{who}: cannot keep the compiled code in {folder} ({exc.strerror or exc}); set SINDYC_EV_CACHE_DIR to a"
            " writable folder"
        ) from None
    return lib


def compiled_nlpsol(
    name: str,
    plugin: str,
    interpreted,
    opts: dict,
    cache_dir: Path | None = None,
    *,
    error: type[Exception] = SindycEvError,
    who: str = "jit",
    keep_interpreted: tuple[str, ...] = (),
):
    """``casadi.nlpsol(name, plugin, ...)`` on the NLP functions of ``interpreted`` compiled to machine code.

    CasADi generates C code for every function the interpreted solver evaluates (objective,
    constraints, their derivatives, the Lagrangian's Hessian) and for its oracle ``nlp``, compiled
    once by :func:`compiled_library`. ``opts`` are the solver's options. ``keep_interpreted``: functions
    (``"nlp_hess_l"``, ``"nlp_jac_g"``) given in ``opts`` (``hess_lag``, ``jac_g``) that are not compiled
    but evaluated as they are (a structured one whose unrolled generated code is very large).
    """
    functions = [interpreted.oracle()] + [
        interpreted.get_function(fn) for fn in interpreted.get_function() if fn not in keep_interpreted
    ]
    return ca.nlpsol(name, plugin, str(compiled_library(functions, cache_dir, error=error, who=who)), opts)


def compiled_function(f, cache_dir: Path | None = None, *, error: type[Exception] = SindycEvError, who: str = "jit"):
    """CasADi function ``f`` compiled to machine code (:func:`compiled_library`), as ``casadi.external``; marked
    (``_sindyc_ev_cannot_fail``) when ``f`` :func:`cannot_fail`, which the external itself no longer shows."""
    ext = ca.external(f.name(), str(compiled_library([f], cache_dir, error=error, who=who)))
    ext._sindyc_ev_cannot_fail = cannot_fail(f)  # type: ignore[attr-defined]  # (a mark of ours on the object)
    return ext


def cannot_fail(f) -> bool:
    """Whether every evaluation of CasADi function ``f`` returns 0: an SX function that calls no other function.
    Its instructions are then arithmetic only, interpreted or as generated C (whose body has no ``return`` but the
    final ``return 0``); a function that calls others, an MX function or an external of unknown origin may fail.
    A compiled one carries its source's answer (:func:`compiled_function`)."""
    marked = getattr(f, "_sindyc_ev_cannot_fail", None)
    if marked is not None:
        return bool(marked)
    answer = f.is_a("SXFunction") and all(f.instruction_id(k) != ca.OP_CALL for k in range(f.n_instructions()))
    try:  # kept on the object: a function bound again (a simulation per call) is not scanned again
        f._sindyc_ev_cannot_fail = answer
    except AttributeError:  # (an object that takes no attribute: answered again next time)
        pass
    return answer


class BufferedCall:
    """A CasADi function evaluated on preallocated numpy arrays (``Function.buffer``).

    The arrays are C-contiguous float64 holding each dense argument's entries in CasADi's
    column-major order; they are bound once, so a call converts nothing and allocates nothing.
    Where the installed CasADi has no buffer interface, a plain call copies into the arrays. The evaluation's
    return code is read after each call, unless the function cannot fail (:func:`~sindyc_ev.codegen.cannot_fail`:
    an SX function of arithmetic only, compiled or not); reading it costs as much as evaluating a small function.
    """

    #: What a failed evaluation or a wrong array raises (:class:`~sindyc_ev.control.casadi_eval.BufferedCall`:
    #: :class:`~sindyc_ev.errors.ControllerError`).
    error: type[Exception] = SindycEvError
    #: Who asked for compiled code, in :meth:`compiled`'s errors.
    who = "jit"

    def __init__(self, f, inputs, outputs, *, error: type[Exception] | None = None):
        if error is not None:  # (this call's own error class, instead of the class's)
            self.error = error
        self.f, self.inputs, self.outputs = f, list(inputs), list(outputs)
        for i, a in enumerate(self.inputs):
            _check_buffer(a, f.nnz_in(i), f"input {i} of {f.name()}", self.error)
        for i, a in enumerate(self.outputs):
            _check_buffer(a, f.nnz_out(i), f"output {i} of {f.name()}", self.error)
        self._buf: Any = None  # CasADi's FunctionBuffer and its evaluation (no type information)
        self._eval: Any = None
        self._check = not cannot_fail(f)
        if hasattr(f, "buffer"):
            self._buf, self._eval = f.buffer()
            for i, a in enumerate(self.inputs):
                self._buf.set_arg(i, memoryview(a.reshape(-1)))
            for i, a in enumerate(self.outputs):
                self._buf.set_res(i, memoryview(a.reshape(-1)))

    def rebind(self, i: int, a) -> None:
        """Bind input ``i`` to array ``a`` instead (the same checks as at construction)."""
        _check_buffer(a, self.f.nnz_in(i), f"input {i} of {self.f.name()}", self.error)
        self.inputs[i] = a
        if self._buf is not None:
            self._buf.set_arg(i, memoryview(a.reshape(-1)))

    def compiled(self) -> Self:
        """The same call, its function compiled (:func:`compiled_function`), on the arrays bound now."""
        return type(self)(compiled_function(self.f, error=self.error, who=self.who), self.inputs, self.outputs)

    def __call__(self) -> None:
        if self._eval is not None:
            self._eval()
            if self._check and self._buf.ret() != 0:
                raise self.error(f"evaluating {self.f.name()} failed (return code {self._buf.ret()})")
            return
        args = [a.reshape(-1).reshape(self.f.size_in(i), order="F") for i, a in enumerate(self.inputs)]
        res = self.f.call(args)
        for a, r in zip(self.outputs, res):
            a.reshape(-1)[:] = np.asarray(r.full()).ravel(order="F")


def _check_buffer(a, nnz: int, what: str, error: type[Exception]) -> None:
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.size == nnz):
        raise error(f"{what}: needs a C-contiguous float64 array of {nnz} entries")
