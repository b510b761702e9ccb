"""Seeded fault injection for the closed loop.

A :class:`FaultSchedule` says, per controller step, what goes wrong:

``fail``
    The controller step raises (a crashed solver); the loop falls back.
``timeout``
    The controller returns, but later than the step budget; its result is
    discarded and the loop falls back (as if the deadline had passed).
``nan``
    One state of the measurement is NaN; the loop holds that state's last valid
    measurement (or falls back when there is none yet).
``missing``
    The whole measurement is missing; the loop holds the last valid one.
``freeze``
    A sensor freezes for a stretch of steps: it keeps reporting the value it had
    when the stretch began. The values are finite and plausible, so they do reach
    the controller (that is the point of the fault); the loop counts the steps.

:func:`~sindyc_ev.ev.drive.run_closed_loop` applies a schedule and counts every
event in ``metrics["faults"]``.

Examples
--------
>>> from sindyc_ev.faults import FaultRates, FaultSchedule
>>> sched = FaultSchedule.draw(100, n_states=3, seed=1, rates=FaultRates(fail=0.05))
>>> sched == FaultSchedule.draw(100, n_states=3, seed=1, rates=FaultRates(fail=0.05))
True
>>> sched.counts()["fail"] == len(sched.fail_steps)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import InjectedFault, ParameterError

__all__ = ["FaultRates", "FaultSchedule", "InjectedFault", "FAULT_KINDS"]

FAULT_KINDS = ("fail", "timeout", "nan", "missing", "freeze")


@dataclass(frozen=True)
class FaultRates:
    """Per-step probabilities of each fault kind (drawn independently per step).

    Parameters
    ----------
    fail : float, default=0.0
        Controller step raises.
    timeout : float, default=0.0
        Controller step overruns its budget.
    nan : float, default=0.0
        One (random) state of the measurement is NaN.
    missing : float, default=0.0
        The measurement is missing.
    freeze : float, default=0.0
        A frozen-sensor stretch starts at this step (on one random state).
    freeze_steps : tuple of int, default=(3, 10)
        Length of a frozen stretch, uniform in [min, max].
    """

    fail: float = 0.0
    timeout: float = 0.0
    nan: float = 0.0
    missing: float = 0.0
    freeze: float = 0.0
    freeze_steps: tuple = (3, 10)

    def __post_init__(self) -> None:
        for name in FAULT_KINDS:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1):
                raise ParameterError(f"{name} must be a probability in [0, 1], got {v!r}")
        fs = self.freeze_steps
        if not (
            isinstance(fs, tuple)
            and len(fs) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in fs)
            and 1 <= fs[0] <= fs[1]
        ):
            raise ParameterError(f"freeze_steps must be (min, max) integers with 1 <= min <= max, got {fs!r}")

    @property
    def any(self) -> bool:
        """True when some rate is positive."""
        return any(getattr(self, k) > 0 for k in FAULT_KINDS)


def _sorted_unique(steps) -> tuple:
    return tuple(sorted({int(k) for k in steps}))


@dataclass(frozen=True)
class FaultSchedule:
    """Which controller steps get which fault.

    Parameters
    ----------
    fail_steps, timeout_steps, missing_steps : tuple of int
        Step indices (0-based) of controller failures, overruns and missing measurements.
    nan_steps : tuple of (int, int)
        ``(step, state_index)``: that state is NaN in that step's measurement.
    freeze : tuple of (int, int, int)
        ``(start_step, n_steps, state_index)``: the sensor of that state reports its
        value at ``start_step`` for ``n_steps`` steps (start included).
    """

    fail_steps: tuple = ()
    timeout_steps: tuple = ()
    nan_steps: tuple = ()
    missing_steps: tuple = ()
    freeze: tuple = ()

    def __post_init__(self) -> None:
        for name in ("fail_steps", "timeout_steps", "missing_steps"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not all(isinstance(k, (int, np.integer)) and k >= 0 for k in v):
                raise ParameterError(f"{name} must be a tuple of step indices >= 0, got {v!r}")
            if len(set(v)) != len(v):
                raise ParameterError(f"{name} has repeated steps: {v!r}")
        if not isinstance(self.nan_steps, tuple) or not all(
            isinstance(e, tuple) and len(e) == 2 and e[0] >= 0 and e[1] >= 0 for e in self.nan_steps
        ):
            raise ParameterError(f"nan_steps must be a tuple of (step, state_index), got {self.nan_steps!r}")
        if len(set(self.nan_steps)) != len(self.nan_steps):
            raise ParameterError(f"nan_steps has repeated entries: {self.nan_steps!r}")
        if not isinstance(self.freeze, tuple) or not all(
            isinstance(e, tuple) and len(e) == 3 and e[0] >= 0 and e[1] >= 1 and e[2] >= 0 for e in self.freeze
        ):
            raise ParameterError(
                f"freeze must be a tuple of (start_step, n_steps >= 1, state_index), got {self.freeze!r}"
            )
        for i, (k0, n0, j0) in enumerate(self.freeze):
            for k1, n1, j1 in self.freeze[i + 1 :]:
                if j0 == j1 and k0 < k1 + n1 and k1 < k0 + n0:
                    raise ParameterError(f"frozen stretches of state {j0} overlap: {(k0, n0)} and {(k1, n1)}")

    @classmethod
    def draw(cls, n_steps: int, *, n_states: int, seed, rates: FaultRates) -> FaultSchedule:
        """A seeded schedule for ``n_steps`` steps (``seed``: int or ``numpy.random.SeedSequence``).

        Frozen stretches are cut at the end of the run and never overlap on one state.
        """
        rng = np.random.default_rng(seed)
        draws = rng.random((5, n_steps))
        which = rng.integers(0, n_states, size=(2, n_steps))
        lengths = rng.integers(rates.freeze_steps[0], rates.freeze_steps[1] + 1, size=n_steps)
        steps = np.arange(n_steps)
        freeze, busy_until = [], np.zeros(n_states, dtype=int)
        for k in steps[draws[4] < rates.freeze]:
            j = int(which[1, k])
            if k < busy_until[j]:
                continue
            n = int(min(lengths[k], n_steps - k))
            freeze.append((int(k), n, j))
            busy_until[j] = k + n
        return cls(
            fail_steps=tuple(int(k) for k in steps[draws[0] < rates.fail]),
            timeout_steps=tuple(int(k) for k in steps[draws[1] < rates.timeout]),
            nan_steps=tuple((int(k), int(which[0, k])) for k in steps[draws[2] < rates.nan]),
            missing_steps=tuple(int(k) for k in steps[draws[3] < rates.missing]),
            freeze=tuple(freeze),
        )

    def counts(self, n_steps: int | None = None) -> dict:
        """Scheduled events per kind (within the first ``n_steps`` steps if given).

        ``freeze`` counts frozen *steps* (the sum of the stretch lengths).
        """
        lim = math.inf if n_steps is None else n_steps
        return {
            "fail": sum(k < lim for k in self.fail_steps),
            "timeout": sum(k < lim for k in self.timeout_steps),
            "nan": sum(k < lim for k, _ in self.nan_steps),
            "missing": sum(k < lim for k in self.missing_steps),
            "freeze": int(sum(max(0, min(k + n, lim) - k) for k, n, _ in self.freeze)),
        }

    def at(self, step: int) -> dict:
        """The faults of one step: ``fail``, ``timeout``, ``missing`` (bool), ``nan`` (state
        indices), ``frozen`` (state index -> step whose measurement the sensor repeats)."""
        frozen = {j: k0 for k0, n, j in self.freeze if k0 <= step < k0 + n}
        return {
            "fail": step in self._fail,
            "timeout": step in self._timeout,
            "missing": step in self._missing,
            "nan": sorted(j for k, j in self.nan_steps if k == step),
            "frozen": frozen,
        }

    @property
    def _fail(self):
        return set(self.fail_steps)

    @property
    def _timeout(self):
        return set(self.timeout_steps)

    @property
    def _missing(self):
        return set(self.missing_steps)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "fail_steps": list(self.fail_steps),
            "timeout_steps": list(self.timeout_steps),
            "nan_steps": [list(e) for e in self.nan_steps],
            "missing_steps": list(self.missing_steps),
            "freeze": [list(e) for e in self.freeze],
        }
