"""BufferedCall reads a call's return code unless the function cannot fail (sindyc_ev.codegen.cannot_fail)."""

import shutil

import casadi as ca
import numpy as np
import pytest

from sindyc_ev.codegen import cannot_fail
from sindyc_ev.control.casadi_eval import BufferedCall, casadi_function
from sindyc_ev.errors import ControllerError


def _arithmetic():
    x = ca.SX.sym("x", 3)
    return ca.Function("arith", [x], [ca.if_else(x[0] > 0, x[1] / x[2], ca.fmax(x[0], 1.0)), ca.sqrt(x[0])])


def test_arithmetic_sx_cannot_fail_but_calls_and_mx_may():
    f = _arithmetic()
    assert cannot_fail(f)
    x = ca.SX.sym("x", 3)
    callee = ca.Function("callee", [x], [ca.sum1(x)], {"never_inline": True})
    calls = ca.Function("calls", [x], [callee(x) + 1.0])  # (an SX call node: the callee may fail)
    assert any(calls.instruction_id(k) == ca.OP_CALL for k in range(calls.n_instructions()))
    assert not cannot_fail(calls)
    z = ca.MX.sym("z", 3)
    assert not cannot_fail(ca.Function("mx", [z], [2 * z]))
    assert not cannot_fail(f.map("mapped", "serial", 2, [], []))


def test_buffered_call_checks_only_what_may_fail():
    a, r0, r1 = np.array([1.0, 2.0, 4.0]), np.zeros(1), np.zeros(1)
    pure = BufferedCall(_arithmetic(), [a], [r0, r1])
    pure()
    assert (r0[0], r1[0]) == (0.5, 1.0) and not pure._check
    z = ca.MX.sym("z", 3)
    checked = BufferedCall(ca.Function("mx", [z], [ca.sum1(z)]), [a], [r0])
    checked()
    assert r0[0] == 7.0 and checked._check


class _Failing:
    """A buffer whose evaluation reports a failure (what ``Function.buffer`` gives for a failed call)."""

    def ret(self):
        return 1


def test_a_failed_call_of_a_checked_function_raises():
    z = ca.MX.sym("z", 3)
    call = BufferedCall(ca.Function("mx", [z], [ca.sum1(z)]), [np.ones(3)], [np.zeros(1)])
    if call._eval is None:
        pytest.skip("CasADi without Function.buffer")
    real = call._buf  # (kept alive: the bound evaluation points into it)
    call._buf = _Failing()
    with pytest.raises(ControllerError, match="mx failed"):
        call()
    call._buf = real


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
def test_a_compiled_function_keeps_its_sources_answer(tmp_path, monkeypatch):
    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x", 3)
    f = _arithmetic()
    compiled = casadi_function("arith", [x], list(f(x)), jit=True)
    assert compiled.is_a("External") or not compiled.is_a("SXFunction")
    assert cannot_fail(compiled)
    a, r0, r1 = np.array([1.0, 2.0, 4.0]), np.zeros(1), np.zeros(1)
    call = BufferedCall(compiled, [a], [r0, r1])
    call()
    assert (r0[0], r1[0]) == (0.5, 1.0) and not call._check


def test_the_answer_is_kept_on_the_function_and_the_error_class_given_per_call():
    """A function bound again (a simulation per call) is not scanned again; a call may raise its caller's error."""
    from sindyc_ev import codegen
    from sindyc_ev.errors import SimulationError

    f = _arithmetic()
    assert cannot_fail(f) and f._sindyc_ev_cannot_fail is True
    z = ca.MX.sym("z", 3)
    g = ca.Function("mx", [z], [ca.sum1(z)])
    assert not cannot_fail(g) and g._sindyc_ev_cannot_fail is False
    with pytest.raises(SimulationError, match="C-contiguous float64"):
        codegen.BufferedCall(f, [np.zeros(2)], [np.zeros(1), np.zeros(1)], error=SimulationError)
    with pytest.raises(ControllerError, match="C-contiguous float64"):
        BufferedCall(f, [np.zeros(2)], [np.zeros(1), np.zeros(1)])
