"""Plant simulator: fixed-step RK4 with zero-order-hold inputs, or adaptive ``solve_ivp``; a
discrete system's map iterated.

Inputs are held constant over each sample interval [t_k, t_{k+1}) (zero-order
hold), either given as an array or computed by a feedback ``policy(t, x)`` at
the start of each interval. The fixed-step integrator takes ``substeps`` RK4
steps per interval; it is the plant of every closed loop in sindyc-ev.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.simulation import simulate
>>> model = make_model("general")
>>> traj = simulate(model, np.arange(0.0, 11.0), model.default_x0(), inputs=np.tile([2000.0, 0.0], (10, 1)))
>>> traj.states.shape, traj.inputs.shape
((11, 3), (11, 2))
>>> round(float(traj["v_mps"][-1]), 2)  # about (2000 N - 223 N rolling) / 2228 kg x 10 s; little drag so slowly
7.99
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from sindyc_ev.errors import DataError, SimulationError
from sindyc_ev.io import atomic_write_text
from sindyc_ev.system import BaseSystem, rk4

__all__ = ["Trajectory", "simulate", "step_plant", "PlantStepper", "casadi_rk4_step", "check_discrete_grid"]

Policy = Callable[[float, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Trajectory:
    """A simulated (or planned) trajectory with named, unit-bearing columns.

    Attributes
    ----------
    model_name : str
        Name of the model that produced it.
    state_names, input_names : tuple of str
        Column names (with units) of ``states`` and ``inputs``.
    time_s : ndarray of shape (n_samples,)
    states : ndarray of shape (n_samples, n_states)
    inputs : ndarray of shape (n_samples, n_inputs)
        Zero-order-hold inputs: row k applies on [t_k, t_{k+1}); the last row
        repeats the last applied input so that every row is complete.
    metadata : dict
        How it was produced (method, substeps, ...).
    column_order : tuple of str, optional
        Order of the state and input columns in CSV files (the system's
        ``column_order``); default: states, then inputs.
    extras : dict of str to ndarray of shape (n_samples,), optional
        Further logged signals, written as CSV columns after the system's (a closed-loop
        excitation's ``dither_NAME`` and ``feedback_NAME``,
        :mod:`sindyc_ev.stabilised_excitation`); never read back as states or inputs.
    """

    model_name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    time_s: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    metadata: dict = field(default_factory=dict)
    column_order: tuple = ()
    extras: dict = field(default_factory=dict)

    @property
    def columns(self) -> tuple[str, ...]:
        """CSV column order: ``t_s``, then the system's columns (EV: ``t_s, s_m, v_mps, soc_pct,
        f_acc_n, f_brake_n`` [``, temp_c, p_cool_w``]), then the :attr:`extras`."""
        order = tuple(self.column_order) or tuple(self.state_names) + tuple(self.input_names)
        return ("t_s",) + order + tuple(self.extras)

    def replace(self, **changes) -> Trajectory:
        """A copy with some fields changed (``dataclasses.replace``)."""
        import dataclasses

        return dataclasses.replace(self, **changes)

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "t_s":
            return self.time_s
        if name in self.state_names:
            return self.states[:, self.state_names.index(name)]
        if name in self.input_names:
            return self.inputs[:, self.input_names.index(name)]
        if name in self.extras:
            return np.asarray(self.extras[name])
        raise KeyError(f"no column {name!r}; available: {', '.join(self.columns)}")

    def final(self) -> dict[str, float]:
        """Final state as a ``{name: value}`` dictionary."""
        return {n: float(v) for n, v in zip(self.state_names, self.states[-1])}

    def to_csv(self, path: str | Path) -> Path:
        """Write the columns of :attr:`columns` to ``path`` (atomically)."""
        cols = self.columns
        data = np.column_stack([self[c] for c in cols])
        lines = [",".join(cols)] + [",".join(f"{v:.10g}" for v in row) for row in data]
        return atomic_write_text(path, "\n".join(lines) + "\n")

    @classmethod
    def from_csv(cls, path: str | Path, model: BaseSystem) -> Trajectory:
        """Read a trajectory written by :meth:`to_csv` for ``model`` (any system).

        The file is read by :func:`sindyc_ev.safe_load.read_csv_rows` (missing, a folder,
        unreadable, oversized: a clear error); every value must be a number.
        """
        from sindyc_ev.safe_load import read_csv_rows, snippet

        header, rows, lines = read_csv_rows(path, "trajectory file")
        if not rows:
            raise DataError(f"{path}: no data rows")
        names = [h.strip() for h in header]
        missing = [c for c in ("t_s",) + model.state_names + model.input_names if c not in names]
        if missing:
            raise DataError(f"{path}: missing column(s) {missing} for the {model.name} model")
        cols = [names.index(c) for c in ("t_s",) + model.state_names + model.input_names]
        data = np.empty((len(rows), len(cols)))
        for k, row in enumerate(rows):
            for j, c in enumerate(cols):
                cell = row[c] if c < len(row) else ""
                try:
                    data[k, j] = float(cell)
                except ValueError:
                    raise DataError(f"{path}, line {lines[k]}: {names[c]} = {snippet(cell)} is not a number") from None
        ns = model.n_states
        return cls.of(model, data[:, 0], data[:, 1 : 1 + ns], data[:, 1 + ns :], {"source": str(path)})

    @classmethod
    def of(cls, system: BaseSystem, time_s, states, inputs, metadata: dict | None = None) -> Trajectory:
        """Arrays (in ``system``'s state and input order) as a Trajectory of ``system``."""
        t = np.asarray(time_s, dtype=float)
        x = np.asarray(states, dtype=float)
        u = np.asarray(inputs, dtype=float)
        if t.ndim != 1 or x.shape != (t.size, system.n_states) or u.shape != (t.size, system.n_inputs):
            raise DataError(
                f"a {system.name} trajectory needs time_s (n,), states (n, {system.n_states}) "
                f"{system.state_names} and inputs (n, {system.n_inputs}) {system.input_names}; got "
                f"{t.shape}, {x.shape} and {u.shape}"
            )
        return cls(
            system.name,
            system.state_names,
            system.input_names,
            t,
            x,
            u,
            dict(metadata or {}),
            tuple(getattr(system, "column_order", ())),
        )


def casadi_rk4_step(f, dt_s: float, substeps: int = 1, name: str = "rk4"):
    """CasADi ``F(x, u) -> x_next``: ``substeps`` RK4 steps of ``f`` over ``dt_s`` with ``u`` held.

    ``f`` is any function with the models' signature ``f(x, u) -> xdot`` (a
    true model's ``casadi_rhs`` or a surrogate's).
    """
    import casadi as ca

    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    return ca.Function(name, [x, u], [rk4(f, x, u, dt_s / substeps, substeps)], ["x", "u"], ["x_next"])


def step_plant(model: BaseSystem, x, u, dt_s: float, substeps: int = 10) -> np.ndarray:
    """One zero-order-hold interval of the plant: ``substeps`` RK4 steps (the system's compiled
    :meth:`~sindyc_ev.system.BaseSystem.casadi_stepper`)."""
    return np.asarray(model.casadi_stepper(float(dt_s), int(substeps))(x, u), dtype=float).ravel()


class PlantStepper:
    """:func:`step_plant` into a given row, on bound buffers: the plant's stepper for each step length is
    evaluated through :class:`~sindyc_ev.codegen.BufferedCall`, so nothing is converted or allocated per call
    (the same numbers as ``step_plant``, tested; timings in ``docs/systems.md``). A stepper with a
    structurally sparse argument or result is called as ``step_plant`` does. One object per loop: its buffers
    are its own, so loops in several threads each hold theirs.

    Parameters
    ----------
    plant : BaseSystem
    substeps : int
        RK4 sub-steps per call.
    """

    def __init__(self, plant, substeps: int):
        self.plant, self.substeps = plant, int(substeps)
        self.x, self.u = np.zeros(plant.n_states), np.zeros(plant.n_inputs)
        self.x_next = np.zeros(plant.n_states)
        self._calls: dict = {}  # step length -> its call (None: called as step_plant does)
        self._by_function: dict = {}  # the same function for several step lengths (a discrete map): one call

    def _call_for(self, dt_s: float):
        from sindyc_ev.codegen import BufferedCall  # (CasADi on first use: a CLI's start-up imports this module)

        f = self.plant.casadi_stepper(float(dt_s), self.substeps)
        key = id(f)
        if key not in self._by_function:
            dense = (
                f.n_in() == 2
                and f.n_out() == 1
                and f.nnz_in(0) == self.x.size
                and f.nnz_in(1) == self.u.size
                and f.nnz_out(0) == self.x_next.size
            )
            call = BufferedCall(f, [self.x, self.u], [self.x_next], error=SimulationError) if dense else None
            self._by_function[key] = (f, call)
        return self._by_function[key][1]

    def __call__(self, x, u, dt_s: float, out: np.ndarray) -> None:
        """Write the plant's state ``dt_s`` after ``x`` under the held input ``u`` into ``out``."""
        try:
            call = self._calls[dt_s]
        except KeyError:
            call = self._calls[dt_s] = self._call_for(dt_s)
        if call is None:
            out[:] = step_plant(self.plant, x, u, dt_s, self.substeps)
            return
        self.x[:] = x
        self.u[:] = u
        call()
        out[:] = self.x_next


def all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` for a state or input vector of a few entries, at a fraction of its cost
    (on vectors this short numpy's ufunc and reduction calls are the whole cost; a loop checks every step)."""
    return all(map(math.isfinite, a.ravel().tolist()))


def _validate_grid(time_s) -> np.ndarray:
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise DataError(f"time_s must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise DataError("time_s must be finite and strictly increasing")
    return t


def check_discrete_grid(model: BaseSystem, t: np.ndarray, method: str = "rk4") -> None:
    """A discrete model is iterated, one map per sample: the grid must step its own ``dt_s``."""
    if method != "rk4":
        raise DataError(f"{model.name} is a discrete system (a step map): method={method!r} has nothing to integrate")
    dts, own = np.diff(t), float(model.dt_s or 0.0)  # (a discrete model always has its dt_s)
    bad = np.flatnonzero(np.abs(dts - own) > 1e-9 * own)
    if bad.size:
        raise DataError(
            f"{model.name} is a discrete system of step {model.dt_s:g} s, but time_s steps "
            f"{dts[bad[0]]:g} s at t = {t[bad[0]]:g} s; simulate it on a grid of step {model.dt_s:g} s"
        )


def simulate(
    model: BaseSystem,
    time_s,
    x0,
    inputs=None,
    *,
    policy: Policy | None = None,
    method: Literal["rk4", "adaptive"] = "rk4",
    substeps: int = 10,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    check_power: bool = True,
) -> Trajectory:
    """Simulate ``model`` on the sample grid ``time_s`` from ``x0``.

    The arguments come in the order of every simulation and closed-loop function of the
    package: model, time, initial state, inputs.

    Parameters
    ----------
    model : System
        Any system (:class:`~sindyc_ev.system.BaseSystem`): an EV model, a registered
        example, a user's system, a surrogate.
    time_s : array-like of shape (n_samples,)
        Sample times (strictly increasing; need not be uniform).
    x0 : array-like of shape (n_states,)
        Initial state, in the order of ``model.state_names``.
    inputs : array-like of shape (n_samples - 1, n_inputs) or (n_samples, n_inputs), optional
        Zero-order-hold inputs; a last row, if given, is ignored (the trajectory's last
        row repeats the last applied input).
    policy : callable ``policy(t_s, x) -> u``, optional
        Feedback evaluated at the start of each interval (instead of ``inputs``).
    method : {"rk4", "adaptive"}, default="rk4"
        Fixed-step RK4 with ``substeps`` steps per interval, or scipy's
        ``solve_ivp`` (RK45, restarted at each interval so that input steps
        are resolved exactly). A discrete system (``kind="discrete"``) is iterated,
        one map per sample, on a grid of its own ``dt_s`` (``"rk4"`` only; ``substeps`` unused).
    substeps : int, default=10
        RK4 steps per sample interval (``method="rk4"``).
    rtol, atol : float, default=1e-8
        Tolerances of ``method="adaptive"``.
    check_power : bool, default=True
        Check each interval with the system's ``check_step`` (its ``step_checker()``, the same check for one
        sample at a time) before it is simulated (the EV models raise
        :class:`~sindyc_ev.errors.BatteryPowerError` when an input asks more power
        than the cell can deliver, instead of saturating silently).

    Returns
    -------
    Trajectory
    """
    order = "simulate(model, time_s, x0, inputs): the time grid comes before the initial state"
    try:
        t = _validate_grid(time_s)
    except DataError as exc:
        raise DataError(f"{exc} ({order})") from None
    n = t.size
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (model.n_states,):
        raise DataError(f"x0 must have shape ({model.n_states},) for {model.state_names}, got {x0.shape} ({order})")
    if not np.all(np.isfinite(x0)):
        raise DataError(f"x0 must be finite, got {x0}")
    if (inputs is None) == (policy is None):
        raise DataError("give exactly one of `inputs` (array) or `policy` (callable)")
    if inputs is not None:
        u_all = np.asarray(inputs, dtype=float)
        if u_all.ndim != 2 or u_all.shape[1] != model.n_inputs or u_all.shape[0] not in (n - 1, n):
            raise DataError(
                f"inputs must have shape ({n - 1}, {model.n_inputs}) or ({n}, "
                f"{model.n_inputs}) for {model.input_names}, got {u_all.shape}"
            )
        if not np.all(np.isfinite(u_all)):
            raise DataError("inputs contain NaN or inf")
    if method not in ("rk4", "adaptive"):
        raise DataError(f"method must be 'rk4' or 'adaptive', got {method!r}")
    if int(substeps) != substeps or substeps < 1:
        raise DataError(f"substeps must be a positive integer, got {substeps!r}")
    if getattr(model, "kind", "continuous") == "discrete":
        check_discrete_grid(model, t, method)

    states = np.empty((n, model.n_states))
    applied = np.empty((n, model.n_inputs))
    states[0] = x0
    plant_step = PlantStepper(model, substeps) if method == "rk4" else None
    checker = getattr(model, "step_checker", None)  # (BaseSystem's; a model of its own may have only check_step)
    check_step = (checker() if checker is not None else model.check_step) if check_power else None
    for k in range(n - 1):
        xk = states[k]
        uk = np.asarray(policy(t[k], xk.copy()), dtype=float) if policy is not None else u_all[k]
        if uk.shape != (model.n_inputs,) or not all_finite(uk):
            raise DataError(
                f"input at t = {t[k]} s must be {model.n_inputs} finite values {model.input_names}, got {uk}"
            )
        if check_step is not None:
            check_step(xk, uk)
        applied[k] = uk
        dt = t[k + 1] - t[k]
        if plant_step is not None:
            plant_step(xk, uk, dt, states[k + 1])
        else:
            from scipy.integrate import solve_ivp  # imported on first use (fast start)

            sol = solve_ivp(
                lambda _t, x, u=uk: model.rhs(x, u), (t[k], t[k + 1]), xk, method="RK45", rtol=rtol, atol=atol
            )
            if not sol.success:
                raise SimulationError(f"solve_ivp failed on [{t[k]}, {t[k + 1]}] s: {sol.message}")
            states[k + 1] = sol.y[:, -1]
        if not all_finite(states[k + 1]):
            raise SimulationError(f"the state became non-finite at t = {t[k + 1]} s: {states[k + 1]}")
    applied[-1] = applied[-2]
    meta = {
        "method": method,
        "substeps": int(substeps) if method == "rk4" and getattr(model, "kind", "") != "discrete" else None,
        "rtol": rtol if method == "adaptive" else None,
        "atol": atol if method == "adaptive" else None,
    }
    if hasattr(model.params, "power_reading"):
        meta["power_reading"] = model.params.power_reading
    return Trajectory.of(model, t, states, applied, meta)


def summary_dict(traj: Trajectory) -> dict:
    """JSON-ready summary with the final state under ``"final"``."""
    return {
        "model": traj.model_name,
        "duration_s": float(traj.time_s[-1] - traj.time_s[0]),
        "samples": int(traj.time_s.size),
        "final": traj.final(),
        "simulation": traj.metadata,
    }


def write_summary(traj: Trajectory, path: str | Path, **extra) -> Path:
    """Write :func:`summary_dict` (plus ``extra`` keys) as JSON, atomically."""
    data = summary_dict(traj)
    data.update(extra)
    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")
