"""Closed loop: a receding-horizon controller on the true nonlinear plant.

The plant is the true system integrated by RK4 with sub-steps; the control is
held for the controller step (zero-order hold); the controller sees the
measured state (optionally with seeded Gaussian noise). A step that fails or
does not converge falls back to the shifted previous solution; it is counted,
and the loop goes on.

Faults (:mod:`sindyc_ev.faults`): a :class:`~sindyc_ev.faults.FaultSchedule` makes
chosen steps fail or overrun, blanks measurements (NaN, missing) or freezes a
sensor; a step that exceeds ``step_budget_s`` counts as a timeout. A NaN or a
missing measurement never reaches the controller: the last valid value of each
state is held (with nothing to hold yet, the step falls back without calling the
controller). Every event is counted in ``metrics["faults"]``.

A controller whose prediction model is a SINDyC surrogate with a training envelope
is also watched for extrapolation: ``metrics["outside_training_envelope_steps"]``
counts the steps whose measured state and applied input lie outside the surrogate's
training data by more than 10 % of a variable's range
(:meth:`~sindyc_ev.identification.surrogate.Surrogate.outside_envelope`; ``None``
for any other prediction model), ``metrics["state_outside_training_envelope_steps"]`` (tracking
runs) those whose state does, which the health verdict reads (:mod:`sindyc_ev.health`).

:func:`simulate_closed_loop` is the loop for any system, and :func:`run_tracking` drives any
system to a reference (metrics: tracking RMSE per state, constraint violations). An
application adds its own run on top of :func:`simulate_closed_loop` and :func:`step_metrics`
(the EV's drive along a road, with energy, band and distance metrics, is
:func:`sindyc_ev.ev.drive.run_closed_loop`). The parts of a step — measuring (:class:`Measurement`),
calling the controller (:func:`call_controller`), accepting or falling back
(:func:`accept_step`, :func:`fallback_input`) — are functions of their own. Each step's
scalars (time, success, status, iterations, solve time, fallback, timeout) go into a
:class:`StepLog` of arrays allocated once for the run; the metrics and ``closed_loop.csv``
are computed from those arrays.

Output feedback: with a :class:`MeasurementSpec` and an estimator
(:mod:`sindyc_ev.estimation`), the controller is given the estimate instead of the state. The
plant's measured signals (declared outputs or states) get Gaussian noise, its state gets process
noise after each step, the estimator is updated with each measurement and propagated with each
applied input, and a controller with a disturbance input (:class:`~sindyc_ev.control.offset_free.OffsetFreeController`)
is told the estimated disturbances. The estimates are logged (``xhat_NAME`` columns) and scored
(``metrics["estimation_rmse"]``).
"""

from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from sindyc_ev.control.base import Controller, StepRecord, all_finite
from sindyc_ev.control.costs import state_limits
from sindyc_ev.errors import DataError, InjectedFault, UsageError
from sindyc_ev.faults import FaultSchedule
from sindyc_ev.io import atomic_write_text, write_json
from sindyc_ev.simulation import PlantStepper, Trajectory, check_discrete_grid, step_plant

__all__ = [
    "ClosedLoopResult",
    "LoopTrace",
    "StepLog",
    "Measurement",
    "MeasurementSpec",
    "estimation_rmse",
    "simulate_closed_loop",
    "run_tracking",
    "tracking_metrics",
    "step_metrics",
    "time_grid",
    "call_controller",
    "accept_step",
    "fallback_input",
    "PlantStepper",
    "reference_disturbance",
    "step_plant",
    "FAULT_COUNTERS",
]

#: Keys of ``metrics["faults"]``: the injected events per kind (``fail``, ``timeout_injected``,
#: ``nan``, ``missing``, ``freeze`` in frozen steps; each counted when injected, also where a
#: missing measurement or a failure masks it), what the loop detected and did
#: (``timeout_budget``: steps over ``step_budget_s``; ``timeout`` = both kinds;
#: ``held_measurement_steps``; ``no_measurement_steps``: nothing valid to hold, fallback
#: without a controller call; ``exception_steps``: controller exceptions other than injected
#: ones; ``fallback_on_fault_steps``: fallbacks in steps with a fault or timeout).
#: Seconds the controller steps of one closed loop may run past their step budget in total: a
#: solver that its time limit cannot stop (FATROP has none) then stops the run, which is FAILED
#: (``stopped_over_budget_at_s``) instead of running on for as long as its solves take.
MAX_BUDGET_OVERRUN_S = 2.0
FAULT_COUNTERS = (
    "fail",
    "timeout",
    "timeout_injected",
    "timeout_budget",
    "nan",
    "missing",
    "freeze",
    "held_measurement_steps",
    "no_measurement_steps",
    "exception_steps",
    "fallback_on_fault_steps",
)


class StepLog:
    """The per-step scalars of a closed loop, in arrays allocated once and filled in place.

    Parameters
    ----------
    n_steps : int
        Capacity: the number of controller steps of the run.
    keep_records : bool, default=True
        Also keep every :class:`StepRecord` (its predicted trajectories and ``info``) in
        :attr:`kept`; with False, :attr:`records` rebuilds records from the arrays alone
        (empty predictions, ``info`` only with ``timeout``, ``solver_time_s`` and ``function_time_s``).

    Attributes
    ----------
    n : int
        Steps logged so far; every array is read up to it (see :meth:`view`).
    t_s, solve_time_s : ndarray of float, shape (n_steps,)
    solver_time_s, function_time_s : ndarray of float, shape (n_steps,)
        The records' ``info["solver_time_s"]`` and ``info["function_time_s"]`` (NaN where a record has none).
    success, fallback, timeout : ndarray of bool, shape (n_steps,)
    iterations : ndarray of int64, shape (n_steps,)
    status_code : ndarray of int32, shape (n_steps,)
        Index into :attr:`statuses`, the table of distinct status strings (first seen first).
    """

    def __init__(self, n_steps: int, keep_records: bool = True):
        n = int(n_steps)
        self.t_s = np.full(n, np.nan)
        self.success = np.zeros(n, dtype=bool)
        self.status_code = np.full(n, -1, dtype=np.int32)
        self.iterations = np.zeros(n, dtype=np.int64)
        self.solve_time_s = np.zeros(n)
        self.solver_time_s = np.full(n, np.nan)
        self.function_time_s = np.full(n, np.nan)
        self.fallback = np.zeros(n, dtype=bool)
        self.timeout = np.zeros(n, dtype=bool)
        self.statuses: list[str] = []
        self._codes: dict[str, int] = {}
        self.kept: list[StepRecord] | None = [] if keep_records else None
        self.n = 0
        self._mv = self._memoryviews()

    def _memoryviews(self) -> tuple:
        # item assignment through a memoryview writes into the array's buffer at a third of
        # the cost of numpy's scalar __setitem__ (measured: benchmarks/bench_loop_overhead.py)
        # (a.data: the array's memoryview; numpy's stubs give ndarray the buffer protocol for Python 3.12+ only)
        return tuple(
            a.data
            for a in (
                self.t_s,
                self.success,
                self.status_code,
                self.iterations,
                self.solve_time_s,
                self.fallback,
                self.timeout,
                self.solver_time_s,
                self.function_time_s,
            )
        )

    def __getstate__(self) -> dict:  # memoryviews do not pickle or deepcopy; they are remade
        return {k: v for k, v in self.__dict__.items() if k != "_mv"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._mv = self._memoryviews()

    def add(self, rec: StepRecord, fallback: bool, timeout: bool = False) -> None:
        """Log one step: the record's scalars into row :attr:`n` (the record itself if kept)."""
        k = self.n
        code = self._codes.get(rec.status)
        if code is None:
            code = self._codes[rec.status] = len(self.statuses)
            self.statuses.append(rec.status)
        t_s, success, status_code, iterations, solve_time_s, fb, to, solver_time_s, function_time_s = self._mv
        t_s[k] = rec.t_s
        success[k] = bool(rec.success)
        status_code[k] = code
        iterations[k] = int(rec.iterations)
        solve_time_s[k] = rec.solve_time_s
        solver_time_s[k] = rec.info.get("solver_time_s", math.nan)
        function_time_s[k] = rec.info.get("function_time_s", math.nan)
        fb[k] = bool(fallback)
        to[k] = bool(timeout)
        if self.kept is not None:
            self.kept.append(rec)
        self.n = k + 1

    @classmethod
    def from_records(cls, records) -> StepLog:
        """The log of a sequence of :class:`StepRecord` (``fallback`` and ``info["timeout"]`` as set)."""
        log = cls(len(records))
        for r in records:
            log.add(r, bool(r.fallback), bool(r.info.get("timeout", False)))
        return log

    def view(self, name: str) -> np.ndarray:
        """The logged part of array ``name`` (a view, shape ``(n,)``)."""
        return getattr(self, name)[: self.n]

    def status(self, k: int) -> str:
        """The status string of step ``k``."""
        return self.statuses[self.status_code[k]]

    @property
    def records(self) -> list[StepRecord]:
        """One :class:`StepRecord` per step: the kept ones, or rebuilt from the arrays."""
        if self.kept is not None:
            return self.kept
        empty = np.empty((0, 0))
        return [
            StepRecord(
                float(self.t_s[k]),
                bool(self.success[k]),
                self.status(k),
                int(self.iterations[k]),
                float(self.solve_time_s[k]),
                empty,
                empty,
                bool(self.fallback[k]),
                self._info(k),
            )
            for k in range(self.n)
        ]

    def _info(self, k: int) -> dict:
        info: dict = {"timeout": True} if self.timeout[k] else {}
        for key in ("solver_time_s", "function_time_s"):
            value = getattr(self, key)[k]
            if math.isfinite(value):
                info[key] = float(value)
        return info


@dataclass
class ClosedLoopResult:
    """The outcome of one closed-loop run.

    Attributes
    ----------
    controller : str
        Controller name.
    trajectory : Trajectory
        Plant states and applied inputs.
    records : list of StepRecord
        One per controller step: the controller's own (with ``fallback`` set by the loop), or, from a
        run with ``keep_records=False``, rebuilt from the log's scalars.
    metrics : dict
        See :func:`tracking_metrics`, or the application's (the EV's
        :func:`sindyc_ev.ev.drive.closed_loop_metrics`).
    log : StepLog, optional
        The per-step scalars as arrays (what ``closed_loop.csv`` and the metrics are made from);
        without it, they are read from ``records``.
    estimates : ndarray (n_samples, n_estimated), optional
        The estimator's estimate of the plant's state and of the disturbances at each sample (the
        filtered one the controller used; the last row predicted), None without an estimator.
    estimate_names : tuple of str
        Names of the estimated signals (states, then disturbances ``d_NAME``).
    """

    controller: str
    trajectory: Trajectory
    records: list[StepRecord]
    metrics: dict = field(default_factory=dict)
    log: StepLog | None = None
    estimates: np.ndarray | None = None
    estimate_names: tuple = ()

    def step_log(self) -> StepLog:
        """:attr:`log`, or the log of :attr:`records` when the result was made without one."""
        return self.log if self.log is not None else StepLog.from_records(self.records)

    def to_csv(self, path: str | Path) -> Path:
        """``closed_loop.csv``: ``t_s``, every state and input by name, ``xhat_NAME`` per estimated signal
        when an estimator ran, ``solve_time_s``, ``status``, ``fallback``.

        Written with :mod:`csv`, so a solver message with commas or line breaks stays one field.
        """
        traj = self.trajectory
        cols = traj.columns
        log = self.step_log()
        times, codes = log.view("solve_time_s").tolist(), log.view("status_code").tolist()
        fallback = log.view("fallback").tolist()
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        columns = [traj[c].tolist() for c in cols]  # Python floats: format as numpy's, cheaper to index
        if self.estimates is not None:
            cols = cols + tuple(f"xhat_{n}" for n in self.estimate_names)
            columns += [self.estimates[:, j].tolist() for j in range(self.estimates.shape[1])]
        writer.writerow(cols + ("solve_time_s", "status", "fallback"))
        for k in range(traj.time_s.size):
            row = [f"{col[k]:.10g}" for col in columns]
            if k < log.n:
                row += [f"{times[k]:.6g}", log.statuses[codes[k]], "1" if fallback[k] else "0"]
            else:
                row += ["", "final", ""]
            writer.writerow(row)
        return atomic_write_text(path, buf.getvalue())

    def write(self, out_dir: str | Path) -> None:
        """Write ``closed_loop.csv`` and ``metrics.json`` into ``out_dir``."""
        out = Path(out_dir)
        self.to_csv(out / "closed_loop.csv")
        write_json(out / "metrics.json", self.metrics)


# -- the parts of a step ---------------------------------------------------------------------------
class Measurement:
    """What the controller is told at each step: the state with noise and faults, never a NaN.

    Parameters
    ----------
    plant : BaseSystem
    noise_std : dict name -> float, optional
        Standard deviation of Gaussian measurement noise per state name.
    noise_seed : int, default=0
    faults : FaultSchedule, optional
    """

    def __init__(self, plant, noise_std: dict | None = None, noise_seed: int = 0, faults: FaultSchedule | None = None):
        n = plant.n_states
        self.sigma = np.zeros(n)
        for name, std in (noise_std or {}).items():
            if name not in plant.state_names:
                raise UsageError(f"noise_std names unknown state {name!r}; states: {plant.state_names}")
            if not np.isfinite(std) or std < 0:
                raise UsageError(f"noise_std[{name!r}] must be a finite number >= 0, got {std}")
            self.sigma[plant.state_names.index(name)] = std
        if faults is not None:
            bad = [j for _, j in faults.nan_steps if j >= n] + [j for _, _, j in faults.freeze if j >= n]
            if bad:
                raise UsageError(f"fault schedule names state index {max(bad)}; the plant has {n} states")
        self.rng = np.random.default_rng(noise_seed)
        self._noise = np.empty(n)
        self.faults, self.n = faults, n
        self.counts = dict.fromkeys(FAULT_COUNTERS, 0)
        self.last_valid: np.ndarray | None = None
        self.frozen: dict[int, float] = {}

    def __call__(self, k: int, x: np.ndarray):
        """``(measured state or None, event of the schedule or None, faulty)`` at step ``k``."""
        z = self.rng.standard_normal(out=self._noise)  # the same draws as standard_normal(n)
        measured = x + np.multiply(self.sigma, z, out=z)
        ev = self.faults.at(k) if self.faults is not None else None
        faulty = False
        c = self.counts
        if ev is not None:
            for j, k0 in ev["frozen"].items():
                if k == k0:
                    self.frozen[j] = measured[j]
                measured[j] = self.frozen[j]
                c["freeze"] += 1
            for j in ev["nan"]:
                measured[j] = np.nan
                c["nan"] += 1
            if ev["missing"]:
                c["missing"] += 1
                measured = None
            c["fail"] += int(ev["fail"])  # counted when injected, even if masked by
            c["timeout_injected"] += int(ev["timeout"])  # a step that never calls the controller
            faulty = bool(ev["frozen"] or ev["nan"] or ev["missing"] or ev["fail"] or ev["timeout"])
        # a NaN or missing measurement never reaches the controller: hold the last valid value
        if measured is None or not all_finite(measured):
            if self.last_valid is None:
                measured = None
            else:
                measured = (
                    np.where(np.isfinite(measured), measured, self.last_valid)
                    if measured is not None
                    else self.last_valid.copy()
                )
                c["held_measurement_steps"] += 1
        if measured is not None:
            self.last_valid = measured.copy()
        return measured, ev, faulty


@dataclass(frozen=True)
class MeasurementSpec:
    """What the plant's sensors give an estimator, and the noise the plant itself sees.

    Parameters
    ----------
    measured : tuple of str
        Measured signals: declared outputs of the plant or state names (unique stems allowed).
    noise_std : dict name -> float, optional
        σ of the Gaussian noise of each measured signal, in its unit (0 where not given).
    process_std : dict state -> float, optional
        σ of the Gaussian noise added to each plant state after every controller step.
    seed : int, default=0
    """

    measured: tuple
    noise_std: dict = field(default_factory=dict)
    process_std: dict = field(default_factory=dict)
    seed: int = 0

    def sensor(self, plant):
        """``(names, measure, process_sigma)`` for ``plant``: the measured signals' full names,
        ``measure(x, u, rng) -> y`` (their values with noise) and the per-state σ of the process noise."""
        from sindyc_ev.estimation.model import resolve_measured

        names = resolve_measured(plant, self.measured)
        sigma = np.zeros(len(names))
        for name, std in self.noise_std.items():
            hits = [i for i, n in enumerate(names) if n == name or n in plant.states.matches(name)]
            if len(hits) != 1 or not (np.isfinite(std) and std >= 0):
                raise UsageError(
                    f"measurement noise of {name!r}: it must name one measured signal "
                    f"({', '.join(names)}) with a finite σ >= 0, got {std}"
                )
            sigma[hits[0]] = std
        w = np.zeros(plant.n_states)
        for name, std in self.process_std.items():
            full = plant.states.resolve(name)
            if not (np.isfinite(std) and std >= 0):
                raise UsageError(f"process noise of {name!r} must be a finite σ >= 0, got {std}")
            w[plant.states.index(full)] = std
        states = [plant.states.index(n) if n in plant.state_names else None for n in names]
        outputs = getattr(plant, "output", None)

        def measure(x, u, rng):
            y = np.empty(len(names))
            out = None
            for i, (n, j) in enumerate(zip(names, states)):
                if j is not None:
                    y[i] = x[j]
                else:
                    out = outputs(x, u) if out is None else out
                    y[i] = float(out[n])
            return y + sigma * rng.standard_normal(len(names))

        return names, measure, w


def estimation_rmse(states: np.ndarray, estimates: np.ndarray, names) -> dict:
    """RMSE of each estimated state against the plant's over the samples after the first
    (``{name: float}``, the state names only, in the order of ``names``)."""
    n = min(states.shape[1], estimates.shape[1])
    err = estimates[1:, :n] - states[1:, :n]
    ok = np.all(np.isfinite(err), axis=1)
    return {names[i]: float(np.sqrt(np.mean(err[ok, i] ** 2))) if ok.any() else float("nan") for i in range(n)}


def call_controller(
    controller: Controller, measured, t_s: float, ev, step_budget_s, counts: dict, n_states: int, n_inputs: int
):
    """One controller call with injected failures, timeouts and exceptions turned into records.

    Returns ``(u or None, record, timed_out)``.
    """
    t0 = time.perf_counter()
    if measured is None:
        counts["no_measurement_steps"] += 1
        return (
            None,
            StepRecord(
                t_s,
                False,
                "no valid measurement",
                0,
                0.0,
                np.empty((0, n_states)),
                np.empty((0, n_inputs)),
                info={"solver_time_s": 0.0},
            ),
            False,
        )
    timed_out = False
    try:
        if ev is not None and ev["fail"]:
            raise InjectedFault(f"injected controller failure at t = {t_s:g} s")
        u, rec = controller.step(measured, t_s)
        elapsed = time.perf_counter() - t0
        if ev is not None and ev["timeout"]:
            timed_out = True
            rec.status = f"timeout (injected): {rec.status}"
        elif step_budget_s is not None and elapsed > step_budget_s:
            counts["timeout_budget"] += 1
            timed_out = True
            rec.status = f"timeout ({elapsed:.3g} s > {step_budget_s:.3g} s): {rec.status}"
        if timed_out:
            rec.info["timeout"] = True
    except Exception as exc:  # a failed step is counted and replaced, never silently dropped
        if not isinstance(exc, InjectedFault):
            counts["exception_steps"] += 1
        rec = StepRecord(
            t_s,
            False,
            f"exception: {type(exc).__name__}: {exc}",
            0,
            time.perf_counter() - t0,
            np.empty((0, n_states)),
            np.empty((0, n_inputs)),
        )
        u = None
    return (None if u is None else np.asarray(u, dtype=float)), rec, timed_out


def accept_step(rec: StepRecord, u, timed_out: bool, n_inputs: int) -> bool:
    """A step's input is applied only if the solve succeeded in time and the input is usable."""
    return bool(rec.success and not timed_out and u is not None and u.shape == (n_inputs,) and all_finite(u))


def fallback_input(last_good: StepRecord | None, steps_since: int, n_inputs: int) -> np.ndarray:
    """The input of the last good solution ``steps_since`` steps on (zeros before any)."""
    if last_good is None:
        return np.zeros(n_inputs)
    seq = last_good.predicted_inputs
    return np.array(seq[min(steps_since, len(seq) - 1)], dtype=float)


# -- the loop -------------------------------------------------------------------------------------
@dataclass
class LoopTrace:
    """What :func:`simulate_closed_loop` returns: the plant's trajectory, the step log, the counts."""

    trajectory: Trajectory
    log: StepLog
    fault_counts: dict
    wall_s: float
    outside_envelope_steps: int | None = None
    estimates: np.ndarray | None = None
    estimate_names: tuple = ()
    estimator_failures: int = 0
    state_outside_envelope_steps: int | None = None

    @property
    def records(self) -> list[StepRecord]:
        """One :class:`StepRecord` per step (:attr:`StepLog.records`)."""
        return self.log.records


class _EnvelopeCounter:
    """The steps a prediction surrogate is asked about points outside its training envelope, as
    :meth:`~sindyc_ev.identification.surrogate.Surrogate.outside_envelope` (its margin, its library
    states and inputs): ``steps`` (any variable outside) and ``state_steps`` (a state outside, what
    the health criterion reads: a controller at an actuator bound the excitation did not reach
    still predicts inside the states it learnt)."""

    def __init__(self, model):
        from sindyc_ev.identification.surrogate import ENVELOPE_MARGIN

        env = model.envelope

        def limits(names, layout):
            rows = []
            for name in names:
                if name in env:
                    lo, hi = env[name]
                    tol = ENVELOPE_MARGIN * (hi - lo)
                    rows.append((layout.index(name), lo - tol, hi + tol))
            return rows

        self._x = limits(model.library_state_names, model.states)
        self._u = limits(model.input_names, model.inputs)
        self.steps = self.state_steps = 0

    def __call__(self, x: np.ndarray, u: np.ndarray) -> None:
        xs, us = x.tolist(), u.tolist()
        state = any(xs[i] < lo or xs[i] > hi for i, lo, hi in self._x)
        self.state_steps += state
        self.steps += state or any(us[i] < lo or us[i] > hi for i, lo, hi in self._u)


def _envelope_check(model, plant) -> _EnvelopeCounter | None:
    """The envelope counter of a prediction model with a training envelope (a Surrogate) with the
    plant's states and inputs, else None."""
    if getattr(model, "outside_envelope", None) is None or getattr(model, "envelope", None) is None:
        return None
    same = tuple(model.state_names) == tuple(plant.state_names) and tuple(model.input_names) == tuple(plant.input_names)
    return _EnvelopeCounter(model) if same else None


class _Sensing:
    """The output-feedback part of a closed loop: plant noise, measurements, estimator calls, estimates."""

    def __init__(self, plant, controller, estimator, measurement, faults, x0, n_samples: int):
        self.plant, self.controller, self.estimator = plant, controller, estimator
        self.failures = 0
        self.estimates: np.ndarray | None = None
        self.process_sigma: np.ndarray | None = None
        if measurement is None:
            if estimator is not None:
                raise UsageError("an estimator needs a MeasurementSpec (which signals the plant measures)")
            return
        self.rng = np.random.default_rng(measurement.seed)
        self.names, self.sense, w = measurement.sensor(plant)
        self.process_sigma = w if np.any(w > 0) else None
        if estimator is None:
            return
        if faults is not None:
            raise UsageError("fault schedules act on full-state measurements; run them without an estimator")
        if tuple(estimator.model.state_names) != tuple(plant.state_names):
            raise UsageError(
                f"the estimator's model has the states {estimator.model.state_names}, the plant {plant.state_names}"
            )
        if not estimator.is_reset:
            estimator.reset(x0)
        self.estimates = np.full((n_samples, estimator.emodel.n_z), np.nan)
        self.u0 = np.zeros(plant.n_inputs)
        self.tell = getattr(controller, "set_disturbance", None)
        self.k = 0

    def estimate(self, k: int, x: np.ndarray, u_held):
        """The estimate at step ``k`` from the plant's measurement (None when the estimator fails)."""
        u = self.u0 if u_held is None else u_held
        self.k = k
        try:
            y = self.sense(x, u, self.rng)
            x_hat = self.estimator.update(y, u)
        except Exception:  # counted; the step falls back
            self.failures += 1
            return None
        self._log(k)
        if self.tell is not None:
            em = self.estimator.emodel
            self.tell({n[2:]: v for n, v in zip(em.names[em.n_x :], self.estimator.disturbance)})
        return x_hat if all_finite(x_hat) else None

    def after_step(self, u: np.ndarray, x_next: np.ndarray) -> None:
        """Propagate the estimator with the applied input; add the process noise to the plant's next state."""
        if self.estimator is not None:
            try:
                self.estimator.predict(u)
                self._log(self.k + 1)
            except Exception:
                self.failures += 1
        if self.process_sigma is not None:
            x_next += self.process_sigma * self.rng.standard_normal(x_next.size)
            if self.plant.enforced_bounds:
                x_next[:] = self.plant.project(x_next)

    def _log(self, k: int) -> None:
        """Row ``k`` of the estimates: the plant's state as estimated, then the disturbances."""
        if self.estimates is None:
            return
        em = self.estimator.emodel
        self.estimates[k, : em.n_x] = self.estimator.state_estimate
        self.estimates[k, em.n_x :] = self.estimator.disturbance

    def result(self) -> tuple:
        if self.estimator is None:
            return None, (), 0
        return self.estimates, tuple(self.estimator.emodel.names), self.failures


def time_grid(t_start: float, t_end: float, duration_s, dt_s: float) -> np.ndarray:
    """The controller steps from ``t_start``: every ``dt_s`` for ``duration_s`` (default: up to
    ``t_end``), never past ``t_end``."""
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise UsageError(f"dt_s must be > 0, got {dt_s}")
    if duration_s is not None and not (np.isfinite(duration_s) and duration_s > 0):
        raise UsageError(f"duration_s must be > 0, got {duration_s}")
    horizon_end = t_end if duration_s is None else t_start + float(duration_s)
    if horizon_end > t_end + 1e-9:
        raise UsageError(f"duration_s = {duration_s} runs past the end ({t_end} s)")
    n_steps = int(np.floor((horizon_end - t_start) / dt_s + 1e-9))  # never past the end
    return t_start + dt_s * np.arange(n_steps + 1)


def simulate_closed_loop(
    controller: Controller,
    plant,
    time_s,
    x0,
    *,
    substeps: int = 10,
    noise_std: dict | None = None,
    noise_seed: int = 0,
    progress: bool = True,
    faults: FaultSchedule | None = None,
    step_budget_s: float | None = None,
    metadata: dict | None = None,
    keep_records: bool = True,
    estimator=None,
    measurement: MeasurementSpec | None = None,
    disturbance=None,
) -> LoopTrace:
    """Run ``controller`` (already set up) against ``plant`` on the grid ``time_s`` from ``x0``.

    Each step's scalars go into the trace's :class:`StepLog`; ``keep_records=False`` keeps
    only those (not the controller's records with their predicted trajectories). With an
    ``estimator`` (:mod:`sindyc_ev.estimation`, on a model with the plant's states; reset to ``x0``
    unless it was reset already) and a ``measurement`` spec, the controller is given the estimate
    from the measured signals; a ``measurement`` alone adds its process noise to the plant. An
    estimator that raises leaves its step without a measurement (a fallback, counted in
    ``estimator_failures``).

    A plant with measured disturbances (``plant.disturbance_names``, the trailing entries of its
    input) needs ``disturbance``: a function ``t_s -> values`` of the disturbances the plant
    actually meets; they replace those entries of whatever the controller (or a fallback) gives,
    and the applied values are logged with the inputs. A discrete plant steps its own ``dt_s``:
    ``time_s`` must too.
    """
    t = np.asarray(time_s, dtype=float)
    if getattr(plant, "kind", "continuous") == "discrete" and t.size > 1:
        check_discrete_grid(plant, t)
    jd = plant.disturbance_index if getattr(plant, "n_disturbances", 0) else None
    if jd is not None and disturbance is None:
        raise UsageError(
            f"{plant.name} has measured disturbances {list(plant.disturbance_names)}: give their values "
            "over time (disturbance=..., in track the reference file's columns of those names)"
        )
    x = np.array(x0, dtype=float)
    if x.shape != (plant.n_states,):
        raise UsageError(f"x0 must have shape ({plant.n_states},), got {x.shape}")
    if step_budget_s is not None and not (np.isfinite(step_budget_s) and step_budget_s > 0):
        raise UsageError(f"step_budget_s must be > 0, got {step_budget_s}")
    if step_budget_s is not None and hasattr(controller, "set_step_budget"):
        controller.set_step_budget(step_budget_s)  # the solvers' own time limit: a slow solve stops at it
    measure = Measurement(plant, noise_std, noise_seed, faults)
    counts = measure.counts
    sensing = _Sensing(plant, controller, estimator, measurement, faults, x, t.size)
    n_steps = t.size - 1
    states = np.empty((n_steps + 1, plant.n_states))
    inputs = np.empty((n_steps + 1, plant.n_inputs))
    states[0] = x
    log = StepLog(n_steps, keep_records)
    plant_step = PlantStepper(plant, substeps)
    last_good: StepRecord | None = None
    since_good = 0
    envelope = _envelope_check(getattr(controller, "model", None), plant)
    wall0 = time.perf_counter()
    stopped_at = stopped_budget_at = None
    overrun_s = 0.0  # seconds the steps ran past their budget, summed
    bar = tqdm(range(n_steps), desc=f"closed loop [{controller.name}]", unit="step", disable=not progress, leave=False)
    for k in bar:
        dt = t[k + 1] - t[k]
        if sensing.estimator is not None:
            measured, ev, faulty = sensing.estimate(k, states[k], inputs[k - 1] if k else None), None, False
        else:
            measured, ev, faulty = measure(k, states[k])
        t_call = time.perf_counter()
        u, rec, timed_out = call_controller(
            controller, measured, t[k], ev, step_budget_s, counts, plant.n_states, plant.n_inputs
        )
        if step_budget_s is not None:
            overrun_s += max(0.0, time.perf_counter() - t_call - step_budget_s)
        accepted = accept_step(rec, u, timed_out, plant.n_inputs)
        if accepted:
            last_good, since_good = rec, 0
        else:
            since_good += 1
            rec.fallback = True
            u = fallback_input(last_good, since_good, plant.n_inputs)
            if faulty or timed_out:
                counts["fallback_on_fault_steps"] += 1
        log.add(rec, not accepted, timed_out)
        inputs[k] = u
        if jd is not None:  # what the plant meets, whatever the controller assumed
            inputs[k, jd] = disturbance(float(t[k]))
            u = inputs[k]
        if envelope is not None and measured is not None:  # what the controller's model was asked about
            envelope(measured, u)
        plant_step(states[k], u, dt, states[k + 1])
        sensing.after_step(u, states[k + 1])
        if not all_finite(states[k + 1]):  # stop: nothing after a non-finite state is a result
            states[k + 2 :] = np.nan
            inputs[k + 1 :] = np.nan
            stopped_at = float(t[k + 1])
            break
        if overrun_s > MAX_BUDGET_OVERRUN_S and k + 1 < n_steps:  # a solver its budget cannot stop
            stopped_budget_at = float(t[k + 1])
            t, states, inputs = t[: k + 2], states[: k + 2], inputs[: k + 2]
            n_steps = k + 1
            if sensing.estimates is not None:
                sensing.estimates = sensing.estimates[: k + 2]
            break
    bar.close()
    if n_steps and np.all(np.isfinite(inputs[-2])):
        inputs[-1] = inputs[-2]
    elif not n_steps:
        inputs[-1] = 0.0
    counts["timeout"] = counts["timeout_injected"] + counts["timeout_budget"]
    meta = {
        "controller": controller.name,
        "dt_s": float(t[1] - t[0]) if n_steps else None,
        "substeps": substeps,
        "stopped_nonfinite_at_s": stopped_at,
        "stopped_over_budget_at_s": stopped_budget_at,
        "budget_overrun_s": overrun_s if step_budget_s is not None else None,
    }
    meta.update(metadata or {})
    traj = Trajectory(
        plant.name,
        plant.state_names,
        plant.input_names,
        t,
        states,
        inputs,
        meta,
        tuple(getattr(plant, "column_order", ())),
    )
    outside = None if envelope is None else envelope.steps
    trace = LoopTrace(traj, log, counts, time.perf_counter() - wall0, outside, *sensing.result())
    trace.state_outside_envelope_steps = None if envelope is None else envelope.state_steps
    return trace


def budget_metrics(trajectory) -> dict:
    """``budget_overrun_s`` (the seconds the steps ran past their budget, summed; None without a
    budget) and ``stopped_over_budget_at_s`` (where the loop stopped because that sum passed
    :data:`MAX_BUDGET_OVERRUN_S`, else None) of a closed loop's trajectory."""
    meta = trajectory.metadata
    return {k: meta.get(k) for k in ("budget_overrun_s", "stopped_over_budget_at_s")}


def _as_log(steps) -> StepLog:
    """A :class:`StepLog`, or the log of a sequence of :class:`StepRecord`."""
    return steps if isinstance(steps, StepLog) else StepLog.from_records(steps)


def step_metrics(steps, total_wall_s: float) -> dict:
    """The step counts and times of a run: ``steps``, ``fallback_steps``, ``failed_steps``,
    ``step_time_ms`` (median / p95 / max), ``solver_time_ms`` (median / p95 of the time inside the
    solver's solve call, over the steps that report it; None where none does), ``function_time_ms`` (the
    same, over the same steps, of the part of it spent in the NLP's CasADi functions: the NMPC's; None for
    the others), ``iterations`` (median / max), ``total_wall_s``; ``steps`` is a :class:`StepLog` or a list
    of :class:`StepRecord`."""
    log = _as_log(steps)
    times_ms = log.view("solve_time_s") * 1e3 if log.n else np.zeros(1)
    iters = log.view("iterations") if log.n else np.zeros(1)

    def stats(ms: np.ndarray) -> dict:
        ms = ms[np.isfinite(ms)]
        return {
            "median": float(np.median(ms)) if ms.size else None,
            "p95": float(np.percentile(ms, 95)) if ms.size else None,
        }

    solver_ms, function_ms = log.view("solver_time_s") * 1e3, log.view("function_time_s") * 1e3
    if np.isfinite(function_ms).any():
        # over the same steps as the solver's time: a step with a solver time and no function time (the loop's own
        # record of a step without a valid measurement) spent none in the functions
        function_ms = np.where(np.isnan(function_ms) & np.isfinite(solver_ms), 0.0, function_ms)

    return {
        "steps": log.n,
        "fallback_steps": int(np.count_nonzero(log.view("fallback"))),
        "failed_steps": int(log.n - np.count_nonzero(log.view("success"))),
        "step_time_ms": {
            "median": float(np.median(times_ms)),
            "p95": float(np.percentile(times_ms, 95)),
            "max": float(times_ms.max()),
        },
        "solver_time_ms": stats(solver_ms),
        "function_time_ms": stats(function_ms),
        "iterations": {"median": float(np.median(iters)), "max": int(iters.max())},
        "total_wall_s": float(total_wall_s),
    }


# -- tracking -------------------------------------------------------------------------------------
def _referenced_state(plant, column: str) -> str | None:
    """The state a reference column names (full name or stem), or None for an input column."""
    from sindyc_ev.errors import SystemDefinitionError

    try:
        return plant.states.resolve(column)
    except SystemDefinitionError:
        plant.inputs.resolve(column)  # neither a state nor an input: say so
        return None


def tracking_metrics(
    traj: Trajectory,
    records: StepLog | list[StepRecord],
    plant,
    reference,
    total_wall_s: float,
    limits: dict | None = None,
    tol: float | None = None,
) -> dict:
    """Metrics of a tracking run, measured on the plant.

    ``tracking_rmse`` {state: RMSE against the reference over the samples after t_0},
    ``constraint_violations`` (samples where any state lies more than ``tol`` of the bound's range
    outside its bound, :func:`~sindyc_ev.health.bound_excess_rel`: the system's ``state_bounds``
    and ``limits``; default ``tol``: :class:`~sindyc_ev.health.HealthCriteria`'s
    ``bound_tolerance_rel``, written as ``bound_tolerance_rel``), ``max_violation`` {state: largest
    excess, 0 inside}, ``max_violation_rel`` {state: the same as a share of the bound's range},
    ``step_time_ms`` {median, p95, max}, ``fallback_steps`` and the counts of :func:`step_metrics`.
    """
    from sindyc_ev.health import HealthCriteria, bound_excess_rel

    tol = HealthCriteria().bound_tolerance_rel if tol is None else float(tol)
    lo, hi = state_limits(plant, limits)
    x = traj.states
    excess = np.maximum(0.0, np.maximum(lo - x, x - hi))
    excess_rel = bound_excess_rel(x, lo, hi, plant.scale_vector(plant.state_names))
    viol = np.any(excess_rel > tol, axis=1)
    rmse = {}
    t = traj.time_s[1:]
    for col in reference.values:
        name = _referenced_state(plant, col)
        if name is None:
            continue
        err = x[1:, plant.states.index(name)] - reference.at(col, t)
        rmse[name] = float(np.sqrt(np.mean(err**2)))
    out = {
        "controller": traj.metadata.get("controller", ""),
        "system": plant.name,
        "tracking_rmse": rmse,
        "constraint_violations": int(np.count_nonzero(viol)),
        "max_violation": {
            n: float(excess[:, i].max())
            for i, n in enumerate(plant.state_names)
            if np.isfinite(lo[i]) or np.isfinite(hi[i])
        },
        "max_violation_rel": {
            n: float(excess_rel[:, i].max())
            for i, n in enumerate(plant.state_names)
            if np.isfinite(lo[i]) or np.isfinite(hi[i])
        },
        "bound_tolerance_rel": tol,
        "final_state": {n: float(v) for n, v in zip(plant.state_names, x[-1])},
    }
    out.update(step_metrics(records, total_wall_s))
    return out


def reference_disturbance(plant, reference):
    """``t_s -> values`` of the plant's measured disturbances read from ``reference``'s columns of
    their names (None for a plant without any); a missing column is a :class:`~sindyc_ev.errors.DataError`
    naming it."""
    names = tuple(getattr(plant, "disturbance_names", ()))
    if not names:
        return None
    missing = [n for n in names if n not in reference.values]
    if missing:
        raise DataError(
            f"the reference has no column {missing[0]!r}: {plant.name} meets the measured disturbance(s) "
            f"{list(names)}; give each as a column of the reference file (its value over time)"
        )
    cols = [np.asarray(reference.values[n], dtype=float) for n in names]
    t_ref = reference.time_s
    return lambda t_s: np.array([np.interp(t_s, t_ref, c) for c in cols])


def run_tracking(
    controller: Controller,
    plant,
    x0=None,
    *,
    duration_s: float | None = None,
    dt_s: float | None = None,
    substeps: int | None = None,
    noise_std: dict | None = None,
    noise_seed: int = 0,
    progress: bool = True,
    faults: FaultSchedule | None = None,
    step_budget_s: float | None = None,
    keep_records: bool = True,
    estimator=None,
    measurement: MeasurementSpec | None = None,
    bound_tolerance_rel: float | None = None,
) -> ClosedLoopResult:
    """Drive ``plant`` with ``controller`` (set up on a :class:`~sindyc_ev.control.costs.TrackingCost`)
    to its reference; metrics of :func:`tracking_metrics` (``bound_tolerance_rel``: its ``tol``).

    Parameters
    ----------
    controller : Controller
        Set up, with a tracking cost (its reference decides how long the loop runs).
    plant : BaseSystem
        The true system.
    x0 : array-like, optional
        Default: the plant's default state.
    duration_s : float, optional
        Default: up to the reference's last time.
    dt_s : float, optional
        Default: the controller's ``settings.dt_s``.
    substeps : int, optional
        RK4 sub-steps of the plant (default: the plant's own).
    keep_records : bool, default=True
        As in :func:`simulate_closed_loop`.
    estimator : Estimator, optional
        Output feedback (:func:`simulate_closed_loop`); the metrics gain ``estimation_rmse`` per
        state and ``estimation``: the estimator, the measured signals, ``failed_steps`` (updates that
        raised: steps without an estimate), ``failed_updates`` (updates replaced by a simpler one, e.g.
        MHE's EKF correction) and the final disturbance estimates.
    measurement : MeasurementSpec, optional
    """
    cost = controller.cost
    reference = getattr(cost, "reference", None)
    if reference is None:
        raise UsageError("run_tracking needs a controller set up with a TrackingCost")
    dt = controller.settings.dt_s if dt_s is None else float(dt_s)
    t = time_grid(float(reference.time_s[0]), reference.t_end, duration_s, dt)
    if t.size < 2:
        raise UsageError(
            f"the reference ({reference.t_end - reference.time_s[0]:g} s) is shorter than one "
            f"controller step ({dt:g} s)"
        )
    x = plant.default_x0() if x0 is None else np.asarray(x0, dtype=float)
    n_sub = plant.substeps if substeps is None else int(substeps)
    trace = simulate_closed_loop(
        controller,
        plant,
        t,
        x,
        substeps=n_sub,
        noise_std=noise_std,
        noise_seed=noise_seed,
        progress=progress,
        faults=faults,
        step_budget_s=step_budget_s,
        keep_records=keep_records,
        estimator=estimator,
        measurement=measurement,
        disturbance=reference_disturbance(plant, reference),
    )
    metrics = tracking_metrics(
        trace.trajectory,
        trace.log,
        plant,
        reference,
        trace.wall_s,
        limits=getattr(cost, "limits", None),
        tol=bound_tolerance_rel,
    )
    metrics["faults"] = trace.fault_counts
    metrics.update(budget_metrics(trace.trajectory))
    metrics["outside_training_envelope_steps"] = trace.outside_envelope_steps
    metrics["state_outside_training_envelope_steps"] = trace.state_outside_envelope_steps
    if summary := controller.solver_summary():
        metrics["solver"] = summary
    if trace.estimates is not None:
        metrics["estimation_rmse"] = estimation_rmse(trace.trajectory.states, trace.estimates, trace.estimate_names)
        n_x = plant.n_states
        metrics["estimation"] = {
            "estimator": estimator.name,
            "measured": list(estimator.emodel.measured),
            "failed_steps": trace.estimator_failures,
            "failed_updates": int(estimator.failed_updates),
            "final_disturbance": {n: float(v) for n, v in zip(trace.estimate_names[n_x:], trace.estimates[-1, n_x:])},
        }
    return ClosedLoopResult(
        controller.name, trace.trajectory, trace.records, metrics, trace.log, trace.estimates, trace.estimate_names
    )
