"""Global reference for the ``energy`` plan of the general model: dynamic programming on a speed grid.

The planner's discrete problem (implicit-midpoint transcription, inputs held
over each interval, ``energy`` objective with its force regulariser) has, for
the general model, a stage cost that depends only on the two speeds of an
interval: with ``v̄ = (v_k + v_{k+1})/2`` and ``Δv = v_{k+1} − v_k`` the speed
defect ``Δv = Δt · a(v̄, u)`` is affine in the force, so the one input that
joins two speeds is found in closed form (traction if it is ≥ 0, otherwise
the friction brake); the SOC drop is ``−Δt · dSOC/dt(v̄, u)`` (the general
model's SOC rate does not depend on SOC) and the distance ``v̄ · Δt``.

Dynamic programming over a grid of ``n_speeds`` speeds spanning the band at
every sample (the initial speed alone at k = 0) then finds the *global*
optimum over all grid paths, with no initial guess and no local minima. The
final-distance window is handled by a Lagrange multiplier μ on distance
(Everett: the path minimising ``J − μ·s_N`` is optimal among all grid paths
of its own distance), found by bisection (μ = 0 if the unconstrained grid optimum already
ends inside the window; the smallest |μ| that brings ``s_N`` to the
window's nearer edge otherwise). The grid restricts the speeds, so the
DP value is an *upper* bound on the continuous optimum that converges as
the grid is refined; a planner result below it by less than the grid error
is expected, one above it by more is a local optimum.

Limitation: the grid problem is not convex, so the distance reached can
jump across the ±ε_s window as μ varies (a duality gap). It does not on the
shipped cycles (and on FTP-75 heads of ≥ 120 s), but can on short windows
that end while accelerating (e.g. the first 60 s of UDDS at 31 speeds);
``feasible`` is then False and the result is not a valid reference.

Examples
--------
>>> from sindyc_ev.ev.cycles import load_cycle
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.ev.dp_reference import dp_energy_reference
>>> ref = dp_energy_reference(make_model("general"), load_cycle("ftp75").head(120), n_speeds=31)
>>> bool(ref.battery_energy_wh > 0 and ref.feasible)
True
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.ev.road import speed_band
from sindyc_ev.ev.roles import VehicleSignals, wh_per_soc_pct

__all__ = ["DPResult", "dp_energy_reference"]


@dataclass(frozen=True, eq=False)
class DPResult:
    """Globally optimal grid path.

    Attributes
    ----------
    time_s : ndarray of shape (N + 1,)
    speed_mps : ndarray of shape (N + 1,)
    distance_m : ndarray of shape (N + 1,)
        Distance travelled (0 at the start).
    inputs : ndarray of shape (N, 2)
        F_acc, F_brake of each interval.
    battery_energy_wh : float
        Σ of the stage energies (Wh).
    objective_wh : float
        Energy plus the force regulariser, the planner's ``energy`` objective.
    multiplier_wh_per_m : float
        The distance multiplier μ.
    feasible : bool
        Final distance inside the window (and SOC never below its bound).
    n_speeds : int
    solve_time_s : float
    """

    time_s: np.ndarray
    speed_mps: np.ndarray
    distance_m: np.ndarray
    inputs: np.ndarray
    battery_energy_wh: float
    objective_wh: float
    multiplier_wh_per_m: float
    feasible: bool
    n_speeds: int
    solve_time_s: float


def _states(model, sig, v, soc):
    """States of ``model`` at speeds ``v`` (any shape), SOC ``soc``, position 0 (shape v.shape + (n_x,))."""
    x = np.zeros(np.shape(v) + (model.n_states,))
    x[..., sig.speed] = v
    x[..., sig.soc] = soc
    return x


def _inputs(model, sig, f_acc, f_brake):
    u = np.zeros(np.shape(f_acc) + (model.n_inputs,))
    u[..., sig.traction] = f_acc
    u[..., sig.brake] = f_brake
    return u


def _stage_tables(
    model, vg: np.ndarray, dt: float, settings: PlannerSettings, soc_ref: float, wh_per_pct: float, chunk: int = 128
):
    """Costs, energies, distances and inputs of every transition, shape (N, n, n)."""
    n_int, n = vg.shape[0] - 1, vg.shape[1]
    cost = np.empty((n_int, n, n))
    energy = np.empty((n_int, n, n))
    f_acc_all = np.empty((n_int, n, n))
    f_brk_all = np.empty((n_int, n, n))
    reg = settings.force_regularisation_wh_per_kn2s
    fmax = settings.max_force_n
    sig = VehicleSignals.of(model)
    iv, isoc = sig.speed, sig.soc
    for a in range(0, n_int, chunk):
        b = min(n_int, a + chunk)
        va = vg[a:b, :, None]
        vb = vg[a + 1 : b + 1, None, :]
        vbar = np.broadcast_to(0.5 * (va + vb), (b - a, n, n))
        dv = np.broadcast_to(vb - va, (b - a, n, n))
        x = _states(model, sig, vbar, soc_ref)
        zero = np.zeros(vbar.shape)
        a0 = model.rhs(x, _inputs(model, sig, zero, zero))[..., iv]
        b_acc = model.rhs(x, _inputs(model, sig, zero + 1000.0, zero))[..., iv] / 1000.0 - a0 / 1000.0
        b_brk = model.rhs(x, _inputs(model, sig, zero, zero + 1000.0))[..., iv] / 1000.0 - a0 / 1000.0
        need = dv / dt - a0
        f_acc = np.where(need >= 0, need / b_acc, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f_brk = np.where(need < 0, need / b_brk, 0.0)
        # where the brake has no effect (v̄ = 0) the transition is possible only without it
        no_brake = np.abs(b_brk) < 1e-12
        bad = (f_acc > fmax) | (f_brk > fmax) | ~np.isfinite(f_brk) | (no_brake & (need < -1e-12))
        f_brk = np.where(no_brake, 0.0, f_brk)
        u = _inputs(model, sig, f_acc, f_brk)
        dsoc = dt * model.rhs(x, u)[..., isoc]
        e = -wh_per_pct * dsoc
        c = e + reg * dt * ((f_acc / 1000.0) ** 2 + (f_brk / 1000.0) ** 2)
        cost[a:b] = np.where(bad, np.inf, c)
        energy[a:b] = e
        f_acc_all[a:b] = f_acc
        f_brk_all[a:b] = f_brk
    return cost, energy, f_acc_all, f_brk_all


def _solve(cost, ds, mu):
    n_int, n, _ = cost.shape
    value = np.zeros(n)
    arg = np.empty((n_int, n), dtype=np.int32)
    for k in range(n_int - 1, -1, -1):
        q = cost[k] - mu * ds[k] + value[None, :]
        arg[k] = np.argmin(q, axis=1)
        value = q[np.arange(n), arg[k]]
    path = np.empty(n_int + 1, dtype=np.int64)
    path[0] = 0
    for k in range(n_int):
        path[k + 1] = arg[k, path[k]]
    return path, value[0]


def dp_energy_reference(
    model, cycle, x0=None, settings: PlannerSettings | None = None, *, n_speeds: int = 61, bisection_steps: int = 40
) -> DPResult:
    """Global grid optimum of the planner's ``energy`` problem for the general model.

    Parameters
    ----------
    model : GeneralModel
        A model with a vectorised numpy ``rhs(x, u)`` and states (s, v, SOC)
        whose speed equation is affine in the two forces (checked).
    cycle : DriveCycle
    x0 : array-like of shape (3,), optional
        Default ``model.default_x0()``.
    settings : PlannerSettings, optional
        Band, bounds and regulariser weight (the planner's defaults).
    n_speeds : int, default=61
        Grid points across the band at each sample (0.05 m/s for ±1.5 m/s).
    bisection_steps : int, default=40
        Bisection steps on the distance multiplier.

    Returns
    -------
    DPResult
    """
    t_start = time.perf_counter()
    if settings is None:
        settings = PlannerSettings()
    sig = VehicleSignals.of(model)
    if sig.has_temperature or sig.cooling is not None or model.n_states != 3 or model.n_inputs != 2:
        raise UsageError("dp_energy_reference needs the general model (states s, v, SOC; inputs F_acc, F_brake)")
    if int(n_speeds) != n_speeds or n_speeds < 2:
        raise UsageError(f"n_speeds must be an integer >= 2, got {n_speeds!r}")
    if x0 is None:
        x0 = model.default_x0()
    x0 = np.asarray(x0, dtype=float)
    _check_affine(model, soc_ref=float(x0[sig.soc]))
    dt = cycle.dt_s
    lower, upper = speed_band(cycle.speed_mps, settings.speed_tolerance_mps, settings.max_speed_mps, settings.stops)
    frac = np.linspace(0.0, 1.0, int(n_speeds))
    vg = lower[:, None] + (upper - lower)[:, None] * frac[None, :]
    vg[0, :] = x0[sig.speed]
    wh_pct = wh_per_soc_pct(model, x0)
    cost, energy, f_acc, f_brk = _stage_tables(model, vg, dt, settings, float(x0[sig.soc]), wh_pct)
    ds = 0.5 * (vg[:-1, :, None] + vg[1:, None, :]) * dt
    lo, hi = cycle.final_distance_bounds(settings.distance_tolerance_m)

    def distance(path):
        return float(np.sum(ds[np.arange(len(path) - 1), path[:-1], path[1:]]))

    path0, _ = _solve(cost, ds, 0.0)
    d0 = distance(path0)
    if lo <= d0 <= hi:
        best, mu = path0, 0.0
    else:
        # distance grows with mu: reward distance (mu > 0) if too short, charge it if too long
        sign = 1.0 if d0 < lo else -1.0
        ok = (lambda d: d >= lo) if sign > 0 else (lambda d: d <= hi)
        mu_in, mu_out, path_out = 0.0, sign, None
        path_out, _ = _solve(cost, ds, mu_out)
        while not ok(distance(path_out)) and abs(mu_out) < 1e6:
            mu_out *= 4.0
            path_out, _ = _solve(cost, ds, mu_out)
        for _ in range(int(bisection_steps)):
            mid = 0.5 * (mu_in + mu_out)
            path, _ = _solve(cost, ds, mid)
            if ok(distance(path)):
                mu_out, path_out = mid, path
            else:
                mu_in = mid
        best, mu = path_out, mu_out
    k = np.arange(len(best) - 1)
    i, j = best[:-1], best[1:]
    speeds = vg[np.arange(len(best)), best]
    dist = np.concatenate([[0.0], np.cumsum(ds[k, i, j])])
    e_total = float(np.sum(energy[k, i, j]))
    c_total = float(np.sum(cost[k, i, j]))
    soc_path = x0[sig.soc] - np.concatenate([[0.0], np.cumsum(energy[k, i, j])]) / wh_pct
    feasible = bool(
        np.isfinite(c_total) and lo - 1e-9 <= dist[-1] <= hi + 1e-9 and soc_path.min() >= settings.min_soc_pct
    )
    return DPResult(
        time_s=np.asarray(cycle.time_s, dtype=float) - float(cycle.time_s[0]),
        speed_mps=speeds,
        distance_m=dist,
        inputs=np.column_stack([f_acc[k, i, j], f_brk[k, i, j]]),
        battery_energy_wh=e_total,
        objective_wh=c_total,
        multiplier_wh_per_m=float(mu),
        feasible=feasible,
        n_speeds=int(n_speeds),
        solve_time_s=time.perf_counter() - t_start,
    )


def _check_affine(model, soc_ref: float) -> None:
    sig = VehicleSignals.of(model)
    v = np.array([0.0, 0.3, 2.0, 15.0, 40.0])
    x = _states(model, sig, v, soc_ref)
    for j in (sig.traction, sig.brake):
        u1 = np.zeros((v.size, model.n_inputs))
        u2 = np.zeros((v.size, model.n_inputs))
        u1[:, j], u2[:, j] = 1000.0, 7000.0
        a0 = model.rhs(x, np.zeros((v.size, model.n_inputs)))[:, sig.speed]
        a1 = model.rhs(x, u1)[:, sig.speed]
        a2 = model.rhs(x, u2)[:, sig.speed]
        if not np.allclose(a2 - a0, 7.0 * (a1 - a0), rtol=1e-9, atol=1e-12):
            raise UsageError("dp_energy_reference needs a speed equation affine in the forces")
