"""QP back ends side by side (issue 16): OSQP, DAQP and CVXPY on FTP-75, interleaved step by step.

For the general model: plan FTP-75 once (IPOPT), identify the linear and the physics-informed
surrogates once; then, per horizon H (10, 20, 40, 80) and repetition, every controller drives
its own closed loop on the true plant, all advanced together one step at a time (in an order
drawn anew every step, seeded, see :func:`run_lockstep`), threads pinned to 1:

``today qp-osqp``, ``today qp``, ``today ltv``
    the branch's starting code path: ``sindyc_ev/control/qp_mpc.py`` of ``--baseline`` (default
    the branch point), loaded from git into this process; the targets are ratios against these;
``qp-osqp``, ``qp-daqp``, ``qp`` (CVXPY), ``ltv osqp``, ``ltv daqp``, ``ltv auto`` (DAQP or OSQP by
    the horizon, ``MPCSettings(qp_solver="auto")``) and ``ltv daqp jit`` (where a C compiler is
    found): the current code;
``osqp.solve()`` / ``daqp solve()`` floors
    a raw solver object given each step's QP of ``qp-osqp`` / ``qp-daqp`` / ``ltv osqp`` /
    ``ltv daqp`` (the same matrices), only its ``solve()`` timed.

Reported: median and p95 of the whole ``step()`` per controller, ratios of medians against
today's step (median over repetitions), closed-loop energy, band violations and fallbacks of
every back end and their agreement (0.05 %). At H = 20 also: the first input of each back end
against the exact solution of the same QP (Clarabel at 1e-10, polished on its active set and
certified by the KKT residuals), with OSQP's tolerance swept; the split of CVXPY's step into its
parts; and the energies of the four direct back ends on the other shipped cycles.

    .venv/bin/python benchmarks/bench_qp.py [--horizons 10,20,40,80] [--repeats 3] [--duration S]
                                            [--no-accuracy] [--no-cycles] [--results PATH]
    .venv/bin/python benchmarks/bench_qp.py --vs-solver [--horizons 20,80] [--before REV|none]

``--vs-solver`` (issue 26) runs only the QP lanes of today's code (and the DAQP lanes of ``--before``)
and the NMPC interpreted and compiled, and reports each step against its solver's bare ``solve()`` and
against the solver time it records. Beside each missed target it reports its best case, what the step would
take if everything but the third-party solver's own work took no time: for ``ltv`` on DAQP, DAQP's ``update``
of the step's QP (its new Hessian and rows, factorised against the warm working set) and its ``solve``; for the
compiled NMPC, the interpreted step less the time FATROP spent in the NLP's functions (``info["function_time_s"]``),
the part of its solve that ``--jit`` compiles (outside the solver ``--jit`` also compiles the check of the
derivatives at the first guess, not subtracted). A best case above the target says no work on the project's side
can meet it with that solver and formulation (for DAQP: the condensed QP, warm-started from its last working set).

Prints the tables and the targets, and saves everything to benchmarks/results/qp.json.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import platform
import shutil
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp
from _before import control_module_at  # benchmarks/_before.py (this script's folder is on sys.path)
from threadpoolctl import threadpool_limits

from sindyc_ev.closed_loop import accept_step, fallback_input, step_plant
from sindyc_ev.control.base import StepRecord
from sindyc_ev.control.qp.cvxpy_backend import QPMPC
from sindyc_ev.control.qp.daqp_backend import DAQPMPC
from sindyc_ev.control.qp.ltv import LTVMPC
from sindyc_ev.control.qp.osqp_backend import OSQPMPC
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.drive import closed_loop_metrics
from sindyc_ev.ev.economic import EconomicCost
from sindyc_ev.ev.experiments import make_road, plan_trip, prediction_model
from sindyc_ev.simulation import Trajectory
from sindyc_ev.systems import make_system

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "qp.json"
BASELINE = "9774bda"  # where the branch of issue 16's QP work starts
AGREE_PCT = 0.05
OTHER_CYCLES = ("udds", "hwfet", "us06", "wltc3b")


# -- today's code, in this process ---------------------------------------------------------------------
def load_baseline(rev: str):
    """``sindyc_ev/control/qp_mpc.py`` at ``rev`` as a module of this package (its relative imports
    resolve to today's costs, settings and base classes, which the QP work did not change)."""
    return control_module_at(rev, "qp_mpc")


# -- the case ---------------------------------------------------------------------------------------------
def ftp75_case(duration=None):
    """The general model's plant, FTP-75 (its first ``duration`` s), the energy plan and the nominal road
    (also used by ``bench_peers.py``)."""
    plant = make_system("general")
    cycle = load_cycle("ftp75")
    if duration:
        cycle = cycle.head(duration)
    return plant, cycle, plan_trip(plant, cycle).to_trajectory(), make_road(cycle, None)


def surrogates(plant) -> tuple:
    """The linear (LTI controllers) and physics-informed (LTV) surrogates, identified once."""
    cache: dict = {}
    return prediction_model("linear", plant, cache=cache), prediction_model("physics", plant, cache=cache)


# -- controllers in lock step ---------------------------------------------------------------------------
class Lane:
    """One controller's own closed loop on the plant, advanced one step at a time (fallbacks as in
    :func:`sindyc_ev.closed_loop.simulate_closed_loop`)."""

    def __init__(self, name, ctrl, plant, plan, road, t):
        self.name, self.ctrl, self.plant, self.road, self.t = name, ctrl, plant, road, t
        self.states = np.empty((t.size, plant.n_states))
        self.inputs = np.empty((t.size, plant.n_inputs))
        self.states[0] = plan.states[0]
        self.records, self.times, self.floors = [], [], []
        self.last_good, self.since = None, 0

    def step(self, k: int) -> None:
        x, nu = self.states[k], self.plant.n_inputs
        t0 = time.perf_counter()
        try:
            u, rec = self.ctrl.step(x, self.t[k])
        except Exception as exc:  # counted as a failed step, as the closed loop does
            u, rec = (
                None,
                StepRecord(self.t[k], False, f"exception: {exc}", 0, 0.0, np.empty((0, x.size)), np.empty((0, nu))),
            )
        self.times.append(time.perf_counter() - t0)
        for floor in self.floors:
            floor(rec)
        if accept_step(rec, u, False, nu):
            self.last_good, self.since = rec, 0
        else:
            self.since += 1
            rec.fallback = True
            u = fallback_input(self.last_good, self.since, nu)
        self.records.append(rec)
        self.inputs[k] = u
        self.states[k + 1] = step_plant(self.plant, x, u, self.t[k + 1] - self.t[k], 10)

    def metrics(self) -> dict:
        self.inputs[-1] = self.inputs[-2]
        traj = Trajectory(
            self.plant.name,
            self.plant.state_names,
            self.plant.input_names,
            self.t,
            self.states,
            self.inputs,
            {"controller": self.name},
        )
        m = closed_loop_metrics(traj, self.records, self.plant, self.road, 0.0)
        ms = np.array(self.times) * 1e3
        m["step_time_ms"] = {
            "median": float(np.median(ms)),
            "p95": float(np.percentile(ms, 95)),
            "max": float(ms.max()),
        }
        return m


class OSQPFloor:
    """``osqp.solve()`` alone on the QP a direct OSQP controller just solved (the same P, A, q, l, u)."""

    def __init__(self, ctrl):
        self.ctrl, self.times = ctrl, []
        self.raw = osqp.OSQP()
        self.raw.setup(
            sp.triu(ctrl.P, format="csc"), ctrl._q, self._matrix(), ctrl._lo, ctrl._up, **ctrl._osqp_settings()
        )
        self._stage = ctrl._win_stage

    def _matrix(self):
        c = self.ctrl
        a = c.A0.copy()
        a.data[c._dyn_value_pos] = (
            c._dyn_buf.reshape(-1)
            if getattr(c, "_dyn_buf", None) is not None
            else c._dyn_values(c._a_scaled, c._b_scaled)
        )
        if len(c._win_value_pos):
            a.data[c._win_value_pos] = c._window_values(c._win_stage)
        return a

    def __call__(self, rec) -> None:
        c = self.ctrl
        kw = {"q": c._q, "l": c._lo, "u": c._up}
        if isinstance(c, LTVMPC) or c._win_stage != self._stage:  # the matrix's values changed
            self._stage = c._win_stage
            a = self._matrix()
            kw.update(Ax=a.data, Ax_idx=np.arange(a.nnz))
        self.raw.update(**kw)
        t0 = time.perf_counter()
        self.raw.solve(raise_error=False)
        self.times.append(time.perf_counter() - t0)


class DAQPFloor:
    """DAQP's ``solve()`` alone on the condensed QP a DAQP controller just solved (``times``), and the ``update``
    that hands it the step's data before (``update_times``: LTV, the new Hessian and rows, which DAQP factorises
    against the working set its last solve left)."""

    def __init__(self, ctrl):
        import daqp

        self.b, self.times, self.update_times = ctrl.solver, [], []
        b = self.b
        self.raw = daqp.Model()
        self.raw.settings = b.model.settings
        self.raw.setup(
            b.cond.hessian.copy(), b.cond.f.copy(), b.cond.rows.copy(), b._bu.copy(), b._bl.copy(), b._base_sense.copy()
        )
        self.raw.soft_weights(*b._weights)
        self._rows = b.cond.rows.copy()
        self.lti = b.lti

    def __call__(self, rec) -> None:
        b = self.b
        kw = {"f": b.cond.f, "bupper": b._bu, "blower": b._bl}
        if not self.lti:
            kw.update(H=b.cond.hessian, A=b.cond.rows)
        elif not np.array_equal(self._rows, b.cond.rows):
            self._rows = b.cond.rows.copy()
            kw.update(A=b.cond.rows)
        t0 = time.perf_counter()
        self.raw.update(**kw)
        t1 = time.perf_counter()
        self.raw.solve()
        self.times.append(time.perf_counter() - t1)
        self.update_times.append(t1 - t0)


def make_lanes(h: int, base, models, plant, plan, road, t, jit: bool, only=None) -> list[Lane]:
    """The lanes at horizon ``h`` (``only``: those names alone; ``base`` may then be None)."""
    lin, phy = models
    s = MPCSettings(horizon_steps=h)
    spec = (
        [("today qp-osqp", base.OSQPMPC, lin, s), ("today qp", base.QPMPC, lin, s), ("today ltv", base.LTVMPC, phy, s)]
        if base is not None
        else []
    )
    spec += [
        ("qp-osqp", OSQPMPC, lin, s),
        ("qp-daqp", DAQPMPC, lin, s),
        ("qp", QPMPC, lin, s),
        ("ltv osqp", LTVMPC, phy, s),
        ("ltv daqp", LTVMPC, phy, MPCSettings(horizon_steps=h, qp_solver="daqp")),
        ("ltv auto", LTVMPC, phy, MPCSettings(horizon_steps=h, qp_solver="auto")),
    ]
    if jit:
        spec.append(("qp-daqp jit", DAQPMPC, lin, MPCSettings(horizon_steps=h, jit=True)))
        spec.append(("ltv daqp jit", LTVMPC, phy, MPCSettings(horizon_steps=h, qp_solver="daqp", jit=True)))
    if only is not None:
        spec = [row for row in spec if row[0] in only]

    def build(name, cls, model, st):  # the baseline's controllers take the plan and road in setup()
        if name.startswith("today"):
            return cls(model, st).setup(plan, road)
        return cls(model, EconomicCost(plan, road), st).setup()

    lanes = [Lane(name, build(name, cls, model, st), plant, plan, road, t) for name, cls, model, st in spec]
    by = {ln.name: ln for ln in lanes}
    for name, floor in (
        ("qp-osqp", OSQPFloor),
        ("qp-daqp", DAQPFloor),
        ("qp-daqp jit", DAQPFloor),
        ("ltv osqp", OSQPFloor),
        ("ltv daqp", DAQPFloor),
        ("ltv daqp jit", DAQPFloor),
    ):
        if name in by:
            by[name].floors.append(floor(by[name].ctrl))
    return lanes


def run_lockstep(lanes: list[Lane], n_steps: int, seed: int = 0) -> None:
    """Advance every lane by one step, ``n_steps`` times, the lanes in a random order each time.

    A step's time depends on what ran before it (caches, branch predictors). With the order only
    rotated, each lane always followed the same one, and two lanes running identical code (``ltv daqp``
    and ``ltv auto`` at H = 10) measured 0.49 and 0.40 ms, consistently over three repetitions.
    """
    rng = np.random.default_rng(seed)
    for k in range(n_steps):
        for i in rng.permutation(len(lanes)):
            lanes[i].step(k)


FLOOR_NAMES = {
    ("qp-osqp", 0): "osqp.solve() on qp-osqp's QP",
    ("qp-daqp", 0): "daqp solve() on qp-daqp's QP",
    ("qp-daqp jit", 0): "daqp solve() on qp-daqp jit's QP",
    ("ltv osqp", 0): "osqp.solve() on ltv's QP",
    ("ltv daqp", 0): "daqp solve() on ltv daqp's QP",
    ("ltv daqp jit", 0): "daqp solve() on ltv daqp jit's QP",
}


def horizon_run(h: int, repeats: int, base, models, plant, plan, road, n_steps: int, jit: bool) -> dict:
    t = plan.time_s[0] + np.arange(n_steps + 1) * 1.0
    reps = []
    for r in range(repeats):
        lanes = make_lanes(h, base, models, plant, plan, road, t, jit)
        run_lockstep(lanes, n_steps)
        rep = {ln.name: ln.metrics() for ln in lanes}
        for ln in lanes:
            for i, fl in enumerate(ln.floors):
                ms = np.array(fl.times) * 1e3
                rep[FLOOR_NAMES[(ln.name, i)]] = {
                    "step_time_ms": {
                        "median": float(np.median(ms)),
                        "p95": float(np.percentile(ms, 95)),
                        "max": float(ms.max()),
                    }
                }
        reps.append(rep)
        print(
            f"  H = {h}, repetition {r + 1}/{repeats}: "
            + ", ".join(f"{n} {m['step_time_ms']['median']:.3f}" for n, m in rep.items() if "solve()" not in n)
            + " ms",
            flush=True,
        )
    return summarise_horizon(reps)


def summarise_horizon(reps: list[dict]) -> dict:
    today = {
        "qp-osqp": "today qp-osqp",
        "qp-daqp": "today qp-osqp",
        "qp": "today qp",
        "ltv osqp": "today ltv",
        "ltv daqp": "today ltv",
        "ltv auto": "today ltv",
        "ltv daqp jit": "today ltv",
        "today qp-osqp": "today qp-osqp",
        "today qp": "today qp",
        "today ltv": "today ltv",
        "osqp.solve() on qp-osqp's QP": "today qp-osqp",
        "daqp solve() on qp-daqp's QP": "today qp-osqp",
        "osqp.solve() on ltv's QP": "today ltv",
        "daqp solve() on ltv daqp's QP": "today ltv",
    }
    out = {}
    for name in reps[0]:
        med = [r[name]["step_time_ms"]["median"] for r in reps]
        p95 = [r[name]["step_time_ms"]["p95"] for r in reps]
        ref = today[name]
        ratios = [r[name]["step_time_ms"]["median"] / r[ref]["step_time_ms"]["median"] for r in reps]
        row = {
            "step_ms_median": statistics.median(med),
            "step_ms_p95": statistics.median(p95),
            "ratio_vs": ref,
            "ratio_median": statistics.median(ratios),
            "ratios": ratios,
        }
        m = reps[0][name]
        if "battery_energy_wh" in m:
            row.update(
                {
                    k: m[k]
                    for k in (
                        "battery_energy_wh",
                        "band_violations",
                        "max_band_violation_mps",
                        "fallback_steps",
                        "failed_steps",
                        "final_distance_error_m",
                    )
                }
            )
            row["iterations_median"] = m["iterations"]["median"]
            row["energy_spread_pct_over_repetitions"] = 100.0 * (
                max(r[name]["battery_energy_wh"] for r in reps) / min(r[name]["battery_energy_wh"] for r in reps) - 1
            )
        out[name] = row
    return out


def agreement(rows: dict) -> list[dict]:
    """Energies and band violations of the back ends that solve the same QP."""
    pairs = [
        ("qp-daqp", "qp-osqp"),
        ("qp-daqp", "today qp-osqp"),
        ("qp-osqp", "today qp-osqp"),
        ("qp", "today qp"),
        ("qp", "qp-osqp"),
        ("ltv daqp", "ltv osqp"),
        ("ltv daqp", "today ltv"),
        ("ltv osqp", "today ltv"),
        ("ltv auto", "ltv osqp"),
        ("ltv daqp jit", "ltv daqp"),
    ]
    out = []
    for a, b in pairs:
        if a in rows and b in rows:
            d = 100.0 * (rows[a]["battery_energy_wh"] / rows[b]["battery_energy_wh"] - 1.0)
            out.append(
                {
                    "pair": f"{a} vs {b}",
                    "energy_diff_pct": d,
                    "band_violations": [rows[a]["band_violations"], rows[b]["band_violations"]],
                    "met": abs(d) <= AGREE_PCT and rows[a]["band_violations"] == rows[b]["band_violations"],
                }
            )
    return out


# -- accuracy against the exact QP --------------------------------------------------------------------
def exact_solution(P, q, A, lo, up):
    """The QP's solution: Clarabel at 1e-10, then the KKT system on its active set (numpy), kept if its
    KKT residuals (primal, stationarity, dual sign, complementarity) are the smaller; returns
    (z, largest residual)."""
    import clarabel

    P, A = sp.csc_matrix(P), sp.csr_matrix(A)
    eq = np.flatnonzero(np.isfinite(lo) & (lo == up))
    hi = np.flatnonzero(np.isfinite(up) & (lo != up))
    lw = np.flatnonzero(np.isfinite(lo) & (lo != up))
    ac = sp.vstack([A[eq], A[hi], -A[lw]]).tocsc()
    b = np.concatenate([lo[eq], up[hi], -lo[lw]])
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = st.tol_ktratio = 1e-10
    st.max_iter = 500
    sol = clarabel.DefaultSolver(
        sp.triu(P).tocsc(), q, ac, b, [clarabel.ZeroConeT(eq.size), clarabel.NonnegativeConeT(hi.size + lw.size)], st
    ).solve()
    z, zc = np.array(sol.x), np.array(sol.z)
    y = np.zeros(A.shape[0])
    y[eq] = zc[: eq.size]
    y[hi] += zc[eq.size : eq.size + hi.size]
    y[lw] -= zc[eq.size + hi.size :]
    az = A @ z
    tol = 1e-4 * (1.0 + np.abs(az))
    act_u = (lo != up) & np.isfinite(up) & (y > 0) & (np.abs(az - up) < tol)
    act_l = (lo != up) & np.isfinite(lo) & (y < 0) & (np.abs(az - lo) < tol)
    rows = np.flatnonzero((np.isfinite(lo) & (lo == up)) | act_u | act_l)
    aa = A[rows]
    kkt = sp.bmat([[P, aa.T], [aa, None]]).toarray()
    s = np.linalg.lstsq(kkt, np.concatenate([-q, np.where(act_u, up, lo)[rows]]), rcond=None)[0]
    zp = s[: P.shape[0]]
    yp = np.zeros(A.shape[0])
    yp[rows] = s[P.shape[0] :]
    rp, rc = _kkt_residual(P, q, A, lo, up, zp, yp), _kkt_residual(P, q, A, lo, up, z, y)
    return (zp, rp) if rp <= rc else (z, rc)


def _kkt_residual(P, q, A, lo, up, z, y) -> float:
    az = A @ z
    prim = max(np.max(lo - az), np.max(az - up), 0.0)
    stat = np.max(np.abs(P @ z + q + A.T @ y))
    yp, ym = np.maximum(y, 0.0), np.maximum(-y, 0.0)
    sign = max(np.max(yp[~np.isfinite(up)], initial=0.0), np.max(ym[~np.isfinite(lo)], initial=0.0))
    comp = np.max(
        yp * np.abs(np.where(np.isfinite(up), up - az, 0.0)) + ym * np.abs(np.where(np.isfinite(lo), az - lo, 0.0))
    )
    return float(max(prim, stat, sign, comp))


def accuracy_run(label, ctrl, plant, plan, road, t) -> dict:
    """``ctrl``'s own closed loop; at every step its first input against the exact solution of its QP."""
    store = {}
    step_data = ctrl._step_data

    def capture(x, t_s):
        a, b, q, lo, up = step_data(x, t_s)
        store["qp"] = (np.array(a), np.array(b), q.copy(), lo.copy(), up.copy())
        return a, b, q, lo, up

    ctrl._step_data = capture
    lane = Lane(label, ctrl, plant, plan, road, t)
    errs, res = [], []
    for k in range(t.size - 1):
        lane.step(k)
        rec = lane.records[-1]
        if not rec.success:
            continue
        a, b, q, lo, up = store["qp"]
        amat = ctrl.A0.copy()
        amat.data[ctrl._dyn_value_pos] = ctrl._dyn_values(a, b)
        if len(ctrl._win_value_pos):
            amat.data[ctrl._win_value_pos] = ctrl._window_values(ctrl._win_stage)
        z, r = exact_solution(ctrl.P, q, amat, lo, up)
        lay = ctrl.lay
        errs.append(float(np.abs(rec.predicted_inputs[0] - z[lay.n_x : lay.n_x + lay.nu] * ctrl.u_scale).max()))
        res.append(r)
    e = np.array(errs)
    m = lane.metrics()
    return {
        "first_input_error_n": {
            "median": float(np.median(e)),
            "p95": float(np.percentile(e, 95)),
            "max": float(e.max()),
        },
        "exact_kkt_residual": {"p95": float(np.percentile(res, 95)), "max": float(np.max(res))},
        "step_ms_median": m["step_time_ms"]["median"],
        "battery_energy_wh": m["battery_energy_wh"],
        "steps": len(errs),
    }


class PolishedOSQPMPC(OSQPMPC):
    """``qp-osqp`` with OSQP's solution polishing on (an active-set KKT solve after ADMM)."""

    def _osqp_settings(self) -> dict:
        return {**super()._osqp_settings(), "polishing": True}


class PolishedLTVMPC(LTVMPC):
    def _osqp_settings(self) -> dict:
        return {**super()._osqp_settings(), "polishing": True}


def accuracy(models, plant, plan, road, n_steps: int) -> dict:
    lin, phy = models
    t = plan.time_s[0] + np.arange(n_steps + 1) * 1.0
    runs = [
        ("qp-osqp, eps 1e-4 (default)", OSQPMPC, lin, {}),
        ("qp-osqp, eps 1e-5", OSQPMPC, lin, {"tol": 1e-7}),
        ("qp-osqp, eps 1e-6", OSQPMPC, lin, {"tol": 1e-8}),
        ("qp-osqp, eps 1e-5, polished", PolishedOSQPMPC, lin, {"tol": 1e-7}),
        ("qp-daqp", DAQPMPC, lin, {}),
        ("ltv osqp, eps 1e-4 (default)", LTVMPC, phy, {}),
        ("ltv osqp, eps 1e-5", LTVMPC, phy, {"tol": 1e-7}),
        ("ltv osqp, eps 1e-6", LTVMPC, phy, {"tol": 1e-8}),
        ("ltv osqp, eps 1e-5, polished", PolishedLTVMPC, phy, {"tol": 1e-7}),
        ("ltv daqp", LTVMPC, phy, {"qp_solver": "daqp"}),
    ]
    out = {}
    for label, cls, model, kw in runs:
        ctrl = cls(model, EconomicCost(plan, road), MPCSettings(**kw)).setup()
        out[label] = accuracy_run(label, ctrl, plant, plan, road, t)
        a = out[label]
        print(
            f"  {label:32s} first input − exact [N]: median {a['first_input_error_n']['median']:.2g}, "
            f"p95 {a['first_input_error_n']['p95']:.2g}, max {a['first_input_error_n']['max']:.2g}; "
            f"step median {a['step_ms_median']:.3f} ms; exact QP's KKT residual ≤ {a['exact_kkt_residual']['max']:.1e}",
            flush=True,
        )
    return out


# -- CVXPY: where its step goes ------------------------------------------------------------------------
class TimedQPMPC(QPMPC):
    """``qp`` with its step split into parts (the documented get_problem_data → solve_via_data →
    unpack_results path that ``Problem.solve`` takes)."""

    def _build(self):
        super()._build()
        self.parts = {
            k: []
            for k in (
                "data",
                "parameters",
                "get_problem_data",
                "solve_via_data (OSQP interface)",
                "OSQP solve",
                "unpack_results",
                "record",
                "step",
            )
        }

    def _solve(self, x, t_s):
        b = self.solver
        cp = b._cp
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)
        t1 = time.perf_counter()
        b.set_parameters(q, lo, up, self._next_win_stage)
        t2 = time.perf_counter()
        opts = b.options
        data, chain, inv = self.problem.get_problem_data(cp.OSQP, solver_opts=opts)
        t3 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            sol = chain.solve_via_data(self.problem, data, True, False, opts)
            t4 = time.perf_counter()
            self.problem.unpack_results(sol, chain, inv)
        t5 = time.perf_counter()
        out = self._record(t_s, t0, b.result(), x)
        t6 = time.perf_counter()
        osqp_s = float(sol.info.solve_time)
        for k, v in (
            ("data", t1 - t0),
            ("parameters", t2 - t1),
            ("get_problem_data", t3 - t2),
            ("solve_via_data (OSQP interface)", t4 - t3 - osqp_s),
            ("OSQP solve", osqp_s),
            ("unpack_results", t5 - t4),
            ("record", t6 - t5),
            ("step", t6 - t0),
        ):
            self.parts[k].append(v)
        return out


def cvxpy_breakdown(models, plant, plan, road, n_steps: int) -> dict:
    t = plan.time_s[0] + np.arange(n_steps + 1) * 1.0
    lane = Lane("qp (CVXPY, timed)", TimedQPMPC(models[0], EconomicCost(plan, road)).setup(), plant, plan, road, t)
    for k in range(n_steps):
        lane.step(k)
    parts = {k: float(np.median(v)) * 1e3 for k, v in lane.ctrl.parts.items()}
    total = parts["step"]
    print(
        "  CVXPY step, medians: "
        + ", ".join(f"{k} {v:.3f} ms ({100 * v / total:.0f} %)" for k, v in parts.items() if k != "step")
        + f"; step {total:.3f} ms"
    )
    return {"median_ms": parts}


# -- other cycles -------------------------------------------------------------------------------------------
def other_cycles(plant, models, names, duration) -> dict:
    out = {}
    for name in names:
        cycle = load_cycle(name)
        if duration:
            cycle = cycle.head(duration)
        try:
            plan = plan_trip(plant, cycle).to_trajectory()
        except Exception as exc:  # reported, not hidden: the comparison needs a plan
            out[name] = {"error": f"plan failed: {exc}"}
            print(f"  {name}: plan failed ({exc})", flush=True)
            continue
        road = make_road(cycle, None)
        t = plan.time_s[0] + np.arange(int(round(plan.time_s[-1] - plan.time_s[0])) + 1) * 1.0
        lin, phy = models
        lanes = [
            Lane(n, cls(m, EconomicCost(plan, road), s).setup(), plant, plan, road, t)
            for n, cls, m, s in (
                ("qp-osqp", OSQPMPC, lin, MPCSettings()),
                ("qp-daqp", DAQPMPC, lin, MPCSettings()),
                ("ltv osqp", LTVMPC, phy, MPCSettings()),
                ("ltv daqp", LTVMPC, phy, MPCSettings(qp_solver="daqp")),
            )
        ]
        run_lockstep(lanes, t.size - 1)
        rows = {ln.name: ln.metrics() for ln in lanes}
        out[name] = {
            "rows": {
                n: {
                    k: m[k]
                    for k in ("battery_energy_wh", "band_violations", "max_band_violation_mps", "fallback_steps")
                }
                for n, m in rows.items()
            },
            "agreement": agreement(rows),
        }
        print(
            f"  {name}: "
            + "; ".join(
                f"{a['pair']} {a['energy_diff_pct']:+.4f} % (violations "
                f"{a['band_violations'][0]}/{a['band_violations'][1]})"
                for a in out[name]["agreement"]
            ),
            flush=True,
        )
    return out


# -- report ---------------------------------------------------------------------------------------------
def print_horizon(h: int, rows: dict) -> None:
    print(f"\nH = {h}: medians over repetitions")
    print(
        f"  {'controller':32s} {'median ms':>9s} {'p95 ms':>8s} {'ratio':>6s} {'vs':14s} {'energy Wh':>10s} "
        f"{'viol':>4s} {'fallb':>5s} {'iters':>5s}"
    )
    for name, r in rows.items():
        e = (
            f"{r['battery_energy_wh']:10.2f} {r['band_violations']:4d} {r['fallback_steps']:5d} "
            f"{r['iterations_median']:5.0f}"
            if "battery_energy_wh" in r
            else ""
        )
        print(
            f"  {name:32s} {r['step_ms_median']:9.3f} {r['step_ms_p95']:8.3f} {r['ratio_median']:6.3f} "
            f"{r['ratio_vs']:14s} {e}"
        )


def targets(results: dict) -> list[dict]:
    checks = []
    for h, rows in results["horizons"].items():
        for name, limit, what in (
            ("qp-daqp", 0.4, "LTI"),
            ("ltv daqp", 0.4, "LTV"),
            ("ltv auto", 0.4, "LTV, auto"),
            ("ltv daqp jit", 0.4, "LTV, jit"),
            ("qp", 0.6, "CVXPY"),
        ):
            if name in rows:
                r = rows[name]
                checks.append(
                    {
                        "target": f"H = {h}: {what} step ≤ {limit} × today's ({r['ratio_vs']})",
                        "measured": f"{name} {r['step_ms_median']:.3f} ms vs "
                        f"{rows[r['ratio_vs']]['step_ms_median']:.3f} ms: {r['ratio_median']:.2f}×",
                        "met": r["ratio_median"] <= limit,
                    }
                )
        for a in results["agreement"][h]:
            checks.append(
                {
                    "target": f"H = {h}: {a['pair']}: energy within {AGREE_PCT} %, same band violations",
                    "measured": f"{a['energy_diff_pct']:+.4f} %, violations {a['band_violations']}",
                    "met": a["met"],
                }
            )
    return checks


#: Lanes of ``--vs-solver`` (issue 26): the QP steps against their solvers' own solve call.
VS_SOLVER_LANES = ("qp-osqp", "qp-daqp", "qp-daqp jit", "ltv osqp", "ltv daqp", "ltv daqp jit")
#: Where issue 26's QP work starts: ``before ...`` lanes run its DAQP back end and LTV-QP in this process.
VS_SOLVER_BEFORE = "8d0c5ee"


def before_lanes(rev: str, h: int, models, plant, plan, road, t, only=None) -> list[Lane]:
    """``before qp-daqp``, ``before ltv daqp`` (interpreted and jit) and ``before nmpc``: the QP assembly, LTI
    model, OSQP and DAQP back ends, LTV-QP and NMPC of ``rev`` (their other imports resolve to today's costs,
    condensing and transcription), loaded from git into this process."""
    from _before import module_at

    qp = "from sindyc_ev.control.qp."
    old = {f"{qp}{m} import": f"{qp}_before_{m} import" for m in ("assembly", "lti", "osqp_backend", "daqp_backend")}
    module_at(rev, "control.qp.assembly")
    module_at(rev, "control.qp.lti", old)
    osqp = module_at(rev, "control.qp.osqp_backend", old)
    dq = module_at(rev, "control.qp.daqp_backend", old)
    lt = module_at(rev, "control.qp.ltv", old)
    lin, phy = models
    spec = [
        ("before qp-osqp", osqp.OSQPMPC, lin, MPCSettings(horizon_steps=h)),
        ("before qp-daqp", dq.DAQPMPC, lin, MPCSettings(horizon_steps=h)),
        ("before ltv daqp", lt.LTVMPC, phy, MPCSettings(horizon_steps=h, qp_solver="daqp")),
        ("before ltv daqp jit", lt.LTVMPC, phy, MPCSettings(horizon_steps=h, qp_solver="daqp", jit=True)),
    ]
    if only is not None:
        spec = [row for row in spec if row[0] in only]
    lanes = [Lane(n, cls(m, EconomicCost(plan, road), st).setup(), plant, plan, road, t) for n, cls, m, st in spec]
    for ln in lanes:
        ln.floors.append(OSQPFloor(ln.ctrl) if ln.name == "before qp-osqp" else DAQPFloor(ln.ctrl))
    if only is not None and "before nmpc" not in only:
        return lanes
    nm = module_at(rev, "control.nmpc")
    lanes.append(
        Lane(
            "before nmpc",
            nm.NMPC(phy, EconomicCost(plan, road), MPCSettings(horizon_steps=h)).setup(),
            plant,
            plan,
            road,
            t,
        )
    )
    return lanes


def nmpc_lanes(h: int, model, plant, plan, road, t) -> list[Lane]:
    """``nmpc`` (FATROP, the NLP's functions interpreted) and ``nmpc jit`` (compiled, issue 26 item 3)."""
    from sindyc_ev.control.nmpc import NMPC

    return [
        Lane(
            name,
            NMPC(model, EconomicCost(plan, road), MPCSettings(horizon_steps=h, jit=jit)).setup(),
            plant,
            plan,
            road,
            t,
        )
        for name, jit in (("nmpc", False), ("nmpc jit", True))
    ]


def vs_solver(horizons, repeats: int, models, plant, plan, road, n_steps: int, before: str | None) -> dict:
    """Each QP lane's whole ``step()`` against the bare ``solve()`` of its solver on the same QP (the
    floor objects) and against the solver time the step itself records (``info["solver_time_s"]``),
    interleaved in one run; medians over repetitions of the per-run medians."""
    t = plan.time_s[0] + np.arange(n_steps + 1) * 1.0
    out = {}
    for h in horizons:
        reps = []
        for r in range(repeats):
            lanes = make_lanes(h, None, models, plant, plan, road, t, jit=True, only=VS_SOLVER_LANES)
            if before:
                lanes += before_lanes(before, h, models, plant, plan, road, t)
            lanes += nmpc_lanes(h, models[1], plant, plan, road, t)
            run_lockstep(lanes, n_steps, seed=r)
            rep = {}
            for ln in lanes:
                step = float(np.median(ln.times)) * 1e3
                inner = np.array([rec.info.get("solver_time_s", np.nan) for rec in ln.records]) * 1e3
                row = {
                    "step_ms_median": step,
                    "in_step_solver_ms_median": float(np.nanmedian(inner)),
                    "battery_energy_wh": ln.metrics()["battery_energy_wh"],
                }
                if ln.floors:
                    row["bare_solve_ms_median"] = float(np.median(ln.floors[0].times)) * 1e3
                    if hasattr(ln.floors[0], "update_times"):
                        row["bare_update_ms_median"] = float(np.median(ln.floors[0].update_times)) * 1e3
                        row["bare_update_and_solve_ms_median"] = 1e3 * float(
                            np.median(np.add(ln.floors[0].update_times, ln.floors[0].times))
                        )
                fn = [
                    (t, r.info["function_time_s"]) for t, r in zip(ln.times, ln.records) if "function_time_s" in r.info
                ]
                if fn:  # the NMPC: its step with the NLP's function evaluations at no cost (step by step)
                    row["function_ms_median"] = float(np.median([f for _, f in fn])) * 1e3
                    row["step_minus_functions_ms_median"] = float(np.median([t - f for t, f in fn])) * 1e3
                rep[ln.name] = row
            reps.append(rep)
        rows = {}
        for name in reps[0]:
            row = {k: statistics.median(rp[name][k] for rp in reps) for k in reps[0][name]}
            row["step_over_in_step_solver"] = statistics.median(
                rp[name]["step_ms_median"] / rp[name]["in_step_solver_ms_median"] for rp in reps
            )
            if "bare_solve_ms_median" in row:
                row["step_over_bare_solve"] = statistics.median(
                    rp[name]["step_ms_median"] / rp[name]["bare_solve_ms_median"] for rp in reps
                )
            if "bare_update_and_solve_ms_median" in row:  # DAQP's own work on the step's QP, nothing else
                row["best_case_over_bare_solve"] = statistics.median(
                    rp[name]["bare_update_and_solve_ms_median"] / rp[name]["bare_solve_ms_median"] for rp in reps
                )
            rows[name] = row
        for name in list(rows):
            if name.startswith("before ") and name[7:] in rows:
                rows[name[7:]]["step_vs_before"] = statistics.median(
                    rp[name[7:]]["step_ms_median"] / rp[name]["step_ms_median"] for rp in reps
                )
                if "bare_update_and_solve_ms_median" in rows[name[7:]]:
                    rows[name[7:]]["best_case_vs_before"] = statistics.median(
                        rp[name[7:]]["bare_update_and_solve_ms_median"] / rp[name]["step_ms_median"] for rp in reps
                    )
        if "nmpc jit" in rows:
            rows["nmpc jit"]["step_vs_interpreted"] = statistics.median(
                rp["nmpc jit"]["step_ms_median"] / rp["nmpc"]["step_ms_median"] for rp in reps
            )
            rows["nmpc jit"]["best_case_vs_interpreted"] = statistics.median(
                rp["nmpc"]["step_minus_functions_ms_median"] / rp["nmpc"]["step_ms_median"] for rp in reps
            )
            rows["nmpc jit"]["energy_vs_interpreted_pct"] = 100.0 * (
                rows["nmpc jit"]["battery_energy_wh"] / rows["nmpc"]["battery_energy_wh"] - 1.0
            )
        alone = alone_rows(h, repeats, models, plant, plan, road, t, n_steps, before)
        for name, row in alone.items():
            rows[name].update(row)
        print(f"\nH = {h}: step against its solver (medians of {repeats})")
        for name, row in rows.items():
            print(
                f"  {name:18s} step {row['step_ms_median']:7.3f} ms, in-step solver "
                f"{row['in_step_solver_ms_median']:7.3f} ms ({row['step_over_in_step_solver']:5.1f}x)"
                + (
                    f", bare solve() {row['bare_solve_ms_median']:7.3f} ms ({row['step_over_bare_solve']:5.1f}x)"
                    if "bare_solve_ms_median" in row
                    else ""
                )
                + (f", {row['step_vs_before']:.2f}x before" if "step_vs_before" in row else "")
                + (f", {row['step_vs_interpreted']:.2f}x interpreted" if "step_vs_interpreted" in row else "")
                + (f"; best case {row['best_case_over_bare_solve']:.1f}x" if "best_case_over_bare_solve" in row else "")
                + (f", {row['best_case_vs_before']:.2f}x before" if "best_case_vs_before" in row else "")
                + (f"; best case {row['best_case_vs_interpreted']:.2f}x" if "best_case_vs_interpreted" in row else "")
                + f", {row['battery_energy_wh']:.3f} Wh",
                flush=True,
            )
            if "alone_step_ms_median" in row:
                print(
                    f"  {'':18s} alone: step {row['alone_step_ms_median']:7.3f} ms, bare solve() "
                    f"{row['alone_bare_solve_ms_median']:7.3f} ms ({row['alone_step_over_bare_solve']:5.1f}x), in-step "
                    f"solver {row['alone_in_step_solver_ms_median']:7.3f} ms ({row['alone_step_over_in_step_solver']:5.1f}x)"
                    + (f", {row['alone_step_vs_before']:.2f}x before" if "alone_step_vs_before" in row else "")
                    + f"; DAQP's update and solve {row['alone_best_case_over_bare_solve']:.1f}x its solve"
                )
                print(
                    f"  {'':18s} alone, step and bare solve() in one run: step "
                    f"{row['alone_same_run_step_ms_median']:7.3f} ms ({row['alone_same_run_step_over_bare_solve']:5.1f}x)"
                )
        out[str(h)] = rows
    return out


#: Lanes of ``--vs-solver`` also run alone: each closed loop by itself, as a controller runs in use (in lock step
#: every lane's step follows others' and finds the caches filled with their data).
ALONE_LANES = ("qp-daqp", "qp-daqp jit", "ltv daqp", "ltv daqp jit")


def alone_rows(h: int, repeats: int, models, plant, plan, road, t, n_steps: int, before: str | None) -> dict:
    """``alone_*`` figures of :data:`ALONE_LANES` (and their ``before`` lanes): each lane's closed loop run by
    itself, twice: without its floor for the step's median and the solver's time inside the step (a floor's solve
    right after each step would evict the controller's own data from the caches), then with it for the bare
    solve's median; the repetitions alternate today's lanes and the ``before`` ones. The two runs follow each other
    within a second, but this machine's speed can change by 1.5× between them, so the second run's own steps over
    its bare solves are reported too (``alone_same_run_*``: both measured at the same moments, the step after the
    previous step's floor)."""
    names = list(ALONE_LANES)
    if before:
        names += [f"before {n}" for n in ALONE_LANES if n != "qp-daqp jit"]

    def lane(name):
        if name.startswith("before "):
            return before_lanes(before, h, models, plant, plan, road, t, only=(name,))[0]
        return make_lanes(h, None, models, plant, plan, road, t, jit=True, only=(name,))[0]

    reps: dict = {}
    for _ in range(repeats):
        for name in names:
            bare = lane(name)
            bare.floors.clear()
            run_lockstep([bare], n_steps)
            floored = lane(name)
            run_lockstep([floored], n_steps)
            inner = float(np.median([rec.info["solver_time_s"] for rec in bare.records])) * 1e3
            fl = floored.floors[0]
            reps.setdefault(name, []).append(
                (
                    float(np.median(bare.times)) * 1e3,
                    float(np.median(fl.times)) * 1e3,
                    inner,
                    float(np.median(np.add(fl.update_times, fl.times))) * 1e3,
                    float(np.median(floored.times)) * 1e3,
                )
            )
    rows = {}
    for name, runs in reps.items():
        rows[name] = {
            "alone_step_ms_median": statistics.median(r[0] for r in runs),
            "alone_bare_solve_ms_median": statistics.median(r[1] for r in runs),
            "alone_step_over_bare_solve": statistics.median(r[0] / r[1] for r in runs),
            "alone_in_step_solver_ms_median": statistics.median(r[2] for r in runs),
            "alone_step_over_in_step_solver": statistics.median(r[0] / r[2] for r in runs),
            # DAQP's own work on the step's QP (its update and its solve) over its solve: the step at best
            "alone_best_case_over_bare_solve": statistics.median(r[3] / r[1] for r in runs),
            "alone_same_run_step_ms_median": statistics.median(r[4] for r in runs),
            "alone_same_run_step_over_bare_solve": statistics.median(r[4] / r[1] for r in runs),
        }
    for name in ALONE_LANES:
        if name in rows and f"before {name}" in rows:
            rows[name]["alone_step_vs_before"] = statistics.median(
                a[0] / b[0] for a, b in zip(reps[name], reps[f"before {name}"])
            )
    return rows


def vs_solver_targets(horizons: dict) -> list[dict]:
    """Issue 26's targets on the ``--vs-solver`` rows: a DAQP step ≤ 3× its bare solve at H = 20, LTV at
    H = 80 ≤ 0.5× before, the compiled NMPC step ≤ 0.5× the interpreted one."""
    checks = []

    def add(target, value, limit, best=None):
        check = {"target": target, "measured": round(value, 3), "met": bool(value <= limit)}
        if best is not None:  # the step if all but the third-party solver's own work took no time
            check.update(best_case=round(best, 3), reachable=bool(best <= limit))
        checks.append(check)

    r20, r80 = horizons.get("20", {}), horizons.get("80", {})
    for name in ("qp-daqp", "qp-daqp jit", "ltv daqp", "ltv daqp jit"):
        row = r20.get(name, {})
        for prefix, how, best in (
            ("", "", ""),
            ("alone_", ", run alone", "alone_"),
            ("alone_same_run_", ", run alone, step and solve in the same run", "alone_"),
        ):
            if f"{prefix}step_over_bare_solve" in row:
                add(
                    f"H = 20: {name} step ≤ 3 × its bare solve(){how}",
                    row[f"{prefix}step_over_bare_solve"],
                    3.0,
                    row.get(f"{best}best_case_over_bare_solve"),
                )
    for name in ("ltv daqp", "ltv daqp jit"):
        if "step_vs_before" in r80.get(name, {}):
            add(
                f"H = 80: {name} step ≤ 0.5 × before",
                r80[name]["step_vs_before"],
                0.5,
                r80[name].get("best_case_vs_before"),
            )
    for h, rows in horizons.items():
        if "step_vs_interpreted" in rows.get("nmpc jit", {}):
            add(
                f"H = {h}: nmpc jit step ≤ 0.5 × interpreted",
                rows["nmpc jit"]["step_vs_interpreted"],
                0.5,
                rows["nmpc jit"].get("best_case_vs_interpreted"),
            )
    return checks


def write_results(path: Path, out: dict, note: str = "") -> None:
    """``out`` as indented JSON in ``path`` (its folder made), and a line saying so (``note`` after it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nsaved {path}{note}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", default="10,20,40,80")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="first S seconds of the cycles (smoke run)")
    ap.add_argument("--baseline", default=BASELINE, help=f"revision of today's code (default {BASELINE})")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the comparison with the exact QP")
    ap.add_argument("--no-cycles", action="store_true", help="skip the other shipped cycles")
    ap.add_argument("--results", type=Path, default=OUT)
    ap.add_argument(
        "--vs-solver",
        action="store_true",
        help="only the QP steps against their solvers' solve call (issue 26), saved to --results "
        "(default benchmarks/results/qp_vs_solver.json)",
    )
    ap.add_argument(
        "--before",
        default=VS_SOLVER_BEFORE,
        help=f"--vs-solver: revision of the 'before' DAQP lanes ('none': without; default {VS_SOLVER_BEFORE})",
    )
    args = ap.parse_args(argv)
    threadpool_limits(1)
    t_start = time.perf_counter()
    if args.vs_solver:
        plant, cycle, plan, road = ftp75_case(args.duration)
        n_steps = int(round(plan.time_s[-1] - plan.time_s[0]))
        res = {
            "machine": {
                "platform": platform.platform(),
                "python": platform.python_version(),
                "daqp": importlib.metadata.version("daqp"),
                "osqp": osqp.__version__,
            },
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "cycle": cycle.name,
            "steps": n_steps,
            "repeats": args.repeats,
            "threads": 1,
            "before": None if args.before == "none" else args.before,
            "command": "benchmarks/bench_qp.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        }
        res["horizons"] = vs_solver(
            [int(v) for v in args.horizons.split(",")],
            args.repeats,
            surrogates(plant),
            plant,
            plan,
            road,
            n_steps,
            res["before"],
        )
        res["targets"] = vs_solver_targets(res["horizons"])
        for c in res["targets"]:
            best = (
                f" (best case {c['best_case']}: {'reachable' if c['reachable'] else 'not reachable with this solver and formulation'})"
                if "best_case" in c
                else ""
            )
            print(f"  [{'MET ' if c['met'] else 'MISS'}] {c['target']}: {c['measured']}{best}")
        path = OUT.with_name("qp_vs_solver.json") if args.results == OUT else args.results
        res["total_wall_s"] = time.perf_counter() - t_start
        write_results(path, res, f" ({res['total_wall_s']:.0f} s)")
        return
    base = load_baseline(args.baseline)
    plant, cycle, plan, road = ftp75_case(args.duration)
    models = surrogates(plant)
    n_steps = int(round(plan.time_s[-1] - plan.time_s[0]))
    jit = shutil.which("gcc") is not None or shutil.which("cc") is not None
    results = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "osqp": osqp.__version__,
            "daqp": importlib.metadata.version("daqp"),
            "cvxpy": importlib.metadata.version("cvxpy-base"),
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "baseline": args.baseline,
        "cycle": cycle.name,
        "steps": n_steps,
        "repeats": args.repeats,
        "threads": 1,
        "horizons": {},
        "agreement": {},
    }
    for h in (int(v) for v in args.horizons.split(",")):
        rows = horizon_run(h, args.repeats, base, models, plant, plan, road, n_steps, jit)
        results["horizons"][str(h)] = rows
        results["agreement"][str(h)] = agreement(rows)
        print_horizon(h, rows)
    if "20" in results["horizons"] or not args.horizons:
        print("\nCVXPY's step, split (H = 20):")
        results["cvxpy_breakdown"] = cvxpy_breakdown(models, plant, plan, road, n_steps)
    if not args.no_accuracy:
        print("\nfirst input against the exact QP (H = 20, each back end in its own closed loop):")
        results["accuracy"] = accuracy(models, plant, plan, road, n_steps)
    if not args.no_cycles:
        print("\nthe other shipped cycles (H = 20):")
        results["other_cycles"] = other_cycles(plant, models, OTHER_CYCLES, args.duration)
    results["targets"] = targets(results)
    print("\ntargets:")
    for c in results["targets"]:
        print(f"  [{'MET ' if c['met'] else 'MISS'}] {c['target']}: {c['measured']}")
    results["total_wall_s"] = time.perf_counter() - t_start
    write_results(args.results, results, f" ({results['total_wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
