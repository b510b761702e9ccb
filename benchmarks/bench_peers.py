"""sindyc-ev's NMPC (FATROP, IPOPT) beside do-mpc 5.1.2 on the same NLP, and beside today's NMPC.

Every controller runs its own closed loop on the general model's plant over FTP-75 (the energy
plan, the nominal road), all of them in one process and interleaved step by step, so that the
machine's load affects all alike; BLAS threads are pinned to 1 (threadpoolctl). Per horizon
H = 10, 20, 40, 80 and repeat, the step times (median, p95), their ratios, and the closed-loop
energies and band violations are printed and saved to ``benchmarks/results/peers.json``.

Controllers:

``fatrop``, ``ipopt``, ``auto``
    :class:`sindyc_ev.control.nmpc.NMPC` with ``solver="fatrop"`` / ``"ipopt"`` / ``"auto"``: the
    stage-wise implicit-midpoint NLP; ``auto`` is FATROP with IPOPT for the steps FATROP fails
    (counted: ``ipopt_fallback_steps``).
``ipopt_before``
    the NMPC of the branch's starting commit (``--before``, default the commit before issue 16's
    work), loaded from ``git show`` under another module name: today's IPOPT NMPC.
``do_mpc``
    do-mpc 5.1.2 on the same problem: the model from the same CasADi right-hand side, orthogonal
    collocation of degree 1 on a Legendre point (= the implicit midpoint rule), the same stage
    costs, weights, scales, bounds and soft limits (exact L1 penalties), the same IPOPT options.
    do-mpc puts its soft constraints on the state at the start of each interval, stages
    0 … N−1, and has no soft terminal constraint; it therefore gets N = H + 1 intervals, the
    stage-0 rows relaxed and the extra last interval free (no cost but the input regulariser,
    which keeps its input at 0): the optimum over the shared variables is the same, and do-mpc
    carries one interval more (1/H of its NLP). Its warm start is its own (the previous solution,
    unshifted, and the multipliers).

do-mpc must not become a dependency of the package: install it into a separate environment::

    python -m venv /tmp/benchvenv && /tmp/benchvenv/bin/pip install -e .[bench]
    /tmp/benchvenv/bin/python benchmarks/bench_peers.py [--horizons 10,20,40,80] [--repeats 2]
    /tmp/benchvenv/bin/python benchmarks/bench_peers.py --cycles-only   # every shipped cycle, H = 20

Without do-mpc the other controllers are still measured (said in the output).

The QP controllers beside the bare solvers on the same matrices (``qp`` in the results): ``qp-osqp``,
``qp-daqp``, ``ltv`` (OSQP) and ``ltv --qp-solver daqp``, each step followed by a raw ``osqp.solve()`` /
DAQP ``solve()`` given that step's QP (the lanes and floors of ``benchmarks/bench_qp.py``); the ratio is
the controller's whole ``step()`` over the solver's own solve. ``--qp-only`` measures only this part and
replaces the ``qp`` section of the results file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import bench_qp as bq  # benchmarks/bench_qp.py: the FTP-75 case, the QP lanes and their floors
import casadi as ca
import numpy as np
from _before import control_module_at  # benchmarks/_before.py (this script's folder is on sys.path)

from sindyc_ev.closed_loop import step_plant
from sindyc_ev.control.nmpc import NMPC, ipopt_options
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.economic import EconomicCost
from sindyc_ev.ev.experiments import make_road, plan_trip
from sindyc_ev.io import write_json
from sindyc_ev.systems import make_system

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "peers.json"
OUT_CYCLES = ROOT / "benchmarks" / "results" / "peers_cycles.json"
#: The branch's starting commit (the NMPC before issue 16's work).
BEFORE = "9774bda"
RELAXED = 1e6  # bound of a relaxed soft row in do-mpc (it takes no infinite parameter)


# -- today's NMPC, from git ----------------------------------------------------------------------
def load_before(commit: str):
    """The NMPC module at ``commit``, importable beside the current one (None without git)."""
    try:
        return control_module_at(commit, "nmpc")
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"no NMPC at {commit} ({exc}); ipopt_before skipped")
        return None


# -- do-mpc -------------------------------------------------------------------------------------
class DoMPC:
    """The NMPC's problem written in do-mpc (see the module docstring); ``step(x, t) -> (u, info)``."""

    name = "do_mpc"

    def __init__(self, plant, plan, road, settings: MPCSettings):
        import do_mpc

        self.plant, self.settings = plant, settings
        self.cost = EconomicCost(plan, road)
        cs = self.cost.bind(plant, settings)
        self.structure, h = cs, settings.horizon_steps
        self._u_prev = np.zeros(plant.n_inputs)
        sig = self.cost.sig
        self.sig = sig
        model = do_mpc.model.Model("continuous", "SX")
        x = [model.set_variable("_x", n) for n in plant.state_names]
        u = [model.set_variable("_u", n) for n in plant.input_names]
        tvp = {
            n: model.set_variable("_tvp", n)
            for n in ("v_ref", "q_w", "soc_lin", "comp_on", "v_lo", "v_hi", "soc_lo", "soc_hi", "s_lo", "s_hi")
        }
        rhs = plant.casadi_rhs(ca.vertcat(*x), ca.vertcat(*u))
        for i, n in enumerate(plant.state_names):
            model.set_rhs(n, rhs[i])
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = h + 1
        mpc.settings.t_step = settings.dt_s
        mpc.settings.state_discretization = "collocation"
        mpc.settings.collocation_type = "legendre"
        mpc.settings.collocation_deg = 1
        mpc.settings.collocation_ni = 1
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = ipopt_options(settings, warm=True)
        v, soc, s = x[sig.speed], x[sig.soc], x[sig.position]
        fa, fb = u[sig.traction], u[sig.brake]
        r = cs.input_weight
        lterm = (
            tvp["q_w"] * (v - tvp["v_ref"]) ** 2
            + r[sig.traction] * fa**2
            + r[sig.brake] * fb**2
            + tvp["comp_on"] * self.cost.settings.complementarity_penalty_wh_per_kn2 * fa / 1e3 * fb / 1e3
            + tvp["soc_lin"] * soc
        )
        mpc.set_objective(lterm=lterm, mterm=ca.SX(0.0))
        mpc.set_rterm(**{n: 0.0 for n in plant.input_names})
        for j, n in enumerate(plant.input_names):
            mpc.bounds["lower", "_u", n] = cs.input_lower[j]
            mpc.bounds["upper", "_u", n] = cs.input_upper[j]
            mpc.scaling["_u", n] = cs.nlp_u_scale[j]
        for i, n in enumerate(plant.state_names):
            if np.isfinite(cs.hard_lower[i]):
                mpc.bounds["lower", "_x", n] = cs.hard_lower[i]
            if np.isfinite(cs.hard_upper[i]):
                mpc.bounds["upper", "_x", n] = cs.hard_upper[i]
            mpc.scaling["_x", n] = cs.nlp_x_scale[i]
        rho_v, rho_soc = cs.soft_weight[0], cs.soft_weight[1]
        for name, expr, rho in (
            ("band_lo", tvp["v_lo"] - v, rho_v),
            ("band_hi", v - tvp["v_hi"], rho_v),
            ("soc_lo", tvp["soc_lo"] - soc, rho_soc),
            ("soc_hi", soc - tvp["soc_hi"], rho_soc),
            ("win_lo", tvp["s_lo"] - s, cs.window_weight),
            ("win_hi", s - tvp["s_hi"], cs.window_weight),
        ):
            mpc.set_nl_cons(name, expr, ub=0.0, soft_constraint=True, penalty_term_cons=float(rho))
        self._template = mpc.get_tvp_template()
        self._data = None
        mpc.set_tvp_fun(lambda t_now: self._template)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.setup()
        self.mpc = mpc
        self._first = True

    def _fill(self, data) -> None:
        """The step's numbers into the tvp template in one assignment (stage 0 relaxed, stage H+1
        unused): numpy writes into an array laid out as the template, then one DM copy."""
        sig, cs, h = self.sig, self.structure, self.settings.horizon_steps
        if self._data is None:
            names = ("q_w", "v_ref", "soc_lin", "comp_on", "v_lo", "v_hi", "soc_lo", "soc_hi", "s_lo", "s_hi")
            self._col = {n: j for j, n in enumerate(names)}
            self._idx = np.array(
                [[int(np.ravel(self._template.f["_tvp", k, n])[0]) for n in names] for k in range(h + 2)]
            )
            self._data = np.zeros(self._template.master.shape[0])
            self._vals = np.zeros((h + 2, len(names)))
        c, v = self._col, self._vals
        v[:] = 0.0
        on = slice(1, h + 1)
        v[on, c["q_w"]] = cs.state_weight[sig.speed]
        v[on, c["v_ref"]] = data.state_ref[:, sig.speed]
        v[on, c["soc_lin"]] = data.state_linear[:, sig.soc]
        v[:h, c["comp_on"]] = 1.0  # u_H (the extra interval) is only regularised
        for col, j, lo in (("v_lo", 0, True), ("v_hi", 0, False), ("soc_lo", 1, True), ("soc_hi", 1, False)):
            v[:, c[col]] = -RELAXED if lo else RELAXED
            v[on, c[col]] = (data.soft_lower if lo else data.soft_upper)[:, j]
        v[:, c["s_lo"]], v[:, c["s_hi"]] = -RELAXED, RELAXED
        v[data.window_stage, c["s_lo"]] = data.window_lower
        v[data.window_stage, c["s_hi"]] = data.window_upper
        self._data[self._idx] = v
        self._template.master = ca.DM(self._data)

    def step(self, x, t_s):
        t0 = time.perf_counter()
        data = self.cost.data(t_s, x, self._u_prev)
        self._fill(data)
        if self._first:
            self.mpc.x0 = np.asarray(x, dtype=float)
            self.mpc.u0 = np.zeros(self.plant.n_inputs)
            self.mpc.set_initial_guess()
            self._first = False
        u = np.asarray(self.mpc.make_step(np.asarray(x, dtype=float).reshape(-1, 1))).ravel()
        stats = self.mpc.solver_stats
        u = np.clip(u, self.structure.input_lower, self.structure.input_upper)
        self._u_prev = u
        status = stats.get("return_status", "unknown")
        return u, {
            "success": status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"),
            "status": status,
            "iterations": int(stats.get("iter_count", 0)),
            "step_s": time.perf_counter() - t0,
        }


# -- the run ------------------------------------------------------------------------------------
def make_controllers(plant, plan, road, h: int, before, with_dompc: bool) -> dict:
    ctrls = {}
    for solver in ("fatrop", "ipopt", "auto"):
        ctrls[solver] = NMPC(plant, EconomicCost(plan, road), MPCSettings(horizon_steps=h, solver=solver)).setup()
    if before is not None:
        ctrls["ipopt_before"] = before.NMPC(plant, settings=MPCSettings(horizon_steps=h)).setup(plan, road)  # old API
    if with_dompc:
        ctrls["do_mpc"] = DoMPC(plant, plan, road, MPCSettings(horizon_steps=h))
    return ctrls


def step_of(ctrl, x, t):
    """(u, success, status, iterations, step wall s) of any of the controllers."""
    if isinstance(ctrl, DoMPC):
        u, info = ctrl.step(x, t)
        return u, info["success"], info["status"], info["iterations"], info["step_s"]
    t0 = time.perf_counter()
    u, rec = ctrl.step(x, t)
    return u, rec.success, rec.status, rec.iterations, time.perf_counter() - t0


def closed_loops(plant, plan, road, h, before, with_dompc, n_steps) -> dict:
    """Every controller's closed loop, interleaved step by step; per controller its step times,
    iterations, failures, energy and band violations."""
    ctrls = make_controllers(plant, plan, road, h, before, with_dompc)
    x = {k: np.array(plan.states[0], dtype=float) for k in ctrls}
    traj = {k: [x[k].copy()] for k in ctrls}
    times = {k: np.empty(n_steps) for k in ctrls}
    iters = {k: np.empty(n_steps, dtype=int) for k in ctrls}
    fails = {k: 0 for k in ctrls}
    last = {k: np.zeros(plant.n_inputs) for k in ctrls}
    for i in range(n_steps):
        t = float(road.time_s[0] + i)
        for k, c in ctrls.items():
            u, ok, status, it, wall = step_of(c, x[k], t)
            if not ok:  # the closed loop's fallback: the last good input
                fails[k] += 1
                u = last[k]
            last[k] = u
            times[k][i], iters[k][i] = wall, it
            x[k] = step_plant(plant, x[k], u, 1.0, 10)
            traj[k].append(x[k].copy())
    out = {}
    sig_v = list(plant.state_names).index("v_mps")
    for k in ctrls:
        states = np.array(traj[k])
        v = states[:, sig_v]
        tt = road.time_s[0] + np.arange(n_steps + 1)
        lo, hi = np.interp(tt, road.time_s, road.lower_mps), np.interp(tt, road.time_s, road.upper_mps)
        viol = np.maximum(lo - v, v - hi)
        out[k] = {
            "step_ms": times[k] * 1e3,
            "iterations": iters[k],
            "failed_steps": fails[k],
            "ipopt_fallback_steps": int(getattr(ctrls[k], "ipopt_fallback_steps", 0)),
            "battery_energy_wh": float(plant.battery_energy_wh(states)),
            "band_violations": int(np.sum(viol > 0.05)),
            "max_band_violation_mps": float(max(viol.max(), 0.0)),
        }
    return out


def first_step_agreement(plant, plan, road, h, with_dompc) -> dict:
    """The first (cold) step from the plan's initial state: first inputs of every controller."""
    ctrls = make_controllers(plant, plan, road, h, None, with_dompc)
    x0 = np.array(plan.states[0], dtype=float)
    u = {k: step_of(c, x0, float(road.time_s[0]))[0] for k, c in ctrls.items()}
    return {f"{k}_minus_ipopt_n": float(np.max(np.abs(u[k] - u["ipopt"]))) for k in u if k != "ipopt"}


def summarise(rows: list[dict]) -> dict:
    """Pooled over the repeats: median and p95 of the step times, and the ratios of the medians."""
    names = rows[0].keys()
    out = {}
    for k in names:
        t = np.concatenate([r[k]["step_ms"] for r in rows])
        it = np.concatenate([r[k]["iterations"] for r in rows])
        out[k] = {
            "median_ms": float(np.median(t)),
            "p95_ms": float(np.percentile(t, 95)),
            "mean_iterations": float(it.mean()),
            "failed_steps": int(sum(r[k]["failed_steps"] for r in rows)),
            "ipopt_fallback_steps": int(sum(r[k]["ipopt_fallback_steps"] for r in rows)),
            "battery_energy_wh": rows[-1][k]["battery_energy_wh"],
            "band_violations": rows[-1][k]["band_violations"],
            "max_band_violation_mps": rows[-1][k]["max_band_violation_mps"],
        }
    ref = out["fatrop"]
    for k in names:
        out[k]["median_vs_fatrop"] = out[k]["median_ms"] / ref["median_ms"]
    return out


def cycles_check(before, horizon: int = 20) -> dict:
    """FATROP, IPOPT and today's NMPC in closed loop on every shipped cycle (nominal road):
    energies and band violations side by side (no do-mpc)."""
    from sindyc_ev.ev.cycles import CYCLE_NAMES

    plant = make_system("general")
    rows = {}
    for name in CYCLE_NAMES:
        cycle = load_cycle(name)
        plan = plan_trip(plant, cycle).to_trajectory()
        road = make_road(cycle, None)
        n_steps = int(round(road.time_s[-1] - road.time_s[0]))
        res = closed_loops(plant, plan, road, horizon, before, False, n_steps)
        row = {
            k: {
                "battery_energy_wh": v["battery_energy_wh"],
                "band_violations": v["band_violations"],
                "max_band_violation_mps": v["max_band_violation_mps"],
                "failed_steps": v["failed_steps"],
                "ipopt_fallback_steps": v["ipopt_fallback_steps"],
                "median_ms": float(np.median(v["step_ms"])),
                "p95_ms": float(np.percentile(v["step_ms"], 95)),
            }
            for k, v in res.items()
        }
        e_i = row["ipopt"]["battery_energy_wh"]
        row["fatrop_vs_ipopt_energy_pct"] = 100.0 * (row["fatrop"]["battery_energy_wh"] / e_i - 1.0)
        row["auto_vs_ipopt_energy_pct"] = 100.0 * (row["auto"]["battery_energy_wh"] / e_i - 1.0)
        row["auto_vs_ipopt_median"] = row["auto"]["median_ms"] / row["ipopt"]["median_ms"]
        if "ipopt_before" in row:
            row["fatrop_vs_before_energy_pct"] = 100.0 * (
                row["fatrop"]["battery_energy_wh"] / row["ipopt_before"]["battery_energy_wh"] - 1.0
            )
        rows[name] = row
        print(
            f"{name:7s} "
            + "  ".join(
                f"{k} {v['battery_energy_wh']:.3f} Wh ({v['band_violations']} viol, "
                f"{v['failed_steps']} failed, {v['median_ms']:.2f} ms)"
                for k, v in row.items()
                if isinstance(v, dict)
            )
            + f"  fatrop vs ipopt {row['fatrop_vs_ipopt_energy_pct']:+.4f} %, auto vs ipopt "
            f"{row['auto_vs_ipopt_energy_pct']:+.4f} % ({row['auto']['ipopt_fallback_steps']} IPOPT steps, "
            f"median x{row['auto_vs_ipopt_median']:.2f})"
        )
    return rows


def qp_peers(horizons, duration, seed: int = 0) -> dict:
    """The QP controllers' whole step against the bare solver's ``solve()`` on the same QP, per horizon."""
    plant, _, plan, road = bq.ftp75_case(duration)
    models = bq.surrogates(plant)
    n_steps = int(round(plan.time_s[-1] - plan.time_s[0]))
    t = plan.time_s[0] + np.arange(n_steps + 1) * 1.0
    names = ("qp-osqp", "qp-daqp", "ltv osqp", "ltv daqp")
    out = {"steps": n_steps, "lanes": list(names), "horizons": {}}
    for h in horizons:
        lanes = bq.make_lanes(h, None, models, plant, plan, road, t, jit=False, only=names)
        bq.run_lockstep(lanes, n_steps, seed)
        rows = {}
        for ln in lanes:
            step_ms = float(np.median(ln.times)) * 1e3
            floor_ms = float(np.median(ln.floors[0].times)) * 1e3
            m = ln.metrics()
            rows[ln.name] = {
                "step_ms_median": step_ms,
                "solver_solve_ms_median": floor_ms,
                "step_over_solve": step_ms / floor_ms,
                "battery_energy_wh": m["battery_energy_wh"],
                "band_violations": m["band_violations"],
                "fallback_steps": m["fallback_steps"],
            }
            print(
                f"  H = {h}: {ln.name:9s} step {step_ms:.3f} ms, its solver's solve() {floor_ms:.3f} ms "
                f"({step_ms / floor_ms:.1f}x)",
                flush=True,
            )
        out["horizons"][str(h)] = rows
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", default="10,20,40,80")
    ap.add_argument("--repeats", type=int, default=2, help="closed loops per horizon (default 2)")
    ap.add_argument("--duration", type=float, default=None, help="only the first S seconds of FTP-75")
    ap.add_argument("--before", default=BEFORE, help=f"commit of today's NMPC (default {BEFORE})")
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="default benchmarks/results/peers.json (peers_cycles.json with --cycles-only)",
    )
    ap.add_argument(
        "--qp-only",
        action="store_true",
        help="only the QP controllers beside the bare OSQP / DAQP solve (the 'qp' section)",
    )
    ap.add_argument(
        "--cycles-only",
        action="store_true",
        help="only FATROP vs IPOPT vs today's NMPC in closed loop on every shipped cycle, H = 20",
    )
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    if args.qp_only:
        path = args.results or OUT
        out = json.loads(path.read_text()) if path.exists() else {}
        out["qp"] = qp_peers([int(v) for v in args.horizons.split(",")], args.duration)
        out["qp"]["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        write_json(path, out)
        print(f"saved the qp section of {path}")
        return
    if args.cycles_only:
        out = {
            "machine": {"platform": platform.platform(), "casadi": ca.__version__, "threads": 1},
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "horizon": 20,
            "cycles": cycles_check(load_before(args.before)),
        }
        write_json(args.results or OUT_CYCLES, out)
        print(f"saved {args.results or OUT_CYCLES}")
        return
    try:
        import do_mpc  # noqa: F401

        with_dompc, dompc_version = True, do_mpc.__version__
    except ImportError:
        with_dompc, dompc_version = False, None
        print("do-mpc is not installed here (pip install -e .[bench] in a separate venv): measured without it")
    before = load_before(args.before)
    plant, cycle, plan, road = bq.ftp75_case(args.duration)
    n_steps = int(round(road.time_s[-1] - road.time_s[0]))
    out = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "casadi": ca.__version__,
            "do_mpc": dompc_version,
            "threads": 1,
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cycle": cycle.name,
        "sindyc_ev": str(Path(sys.modules["sindyc_ev"].__file__).parent),
        "steps": n_steps,
        "repeats": args.repeats,
        "before_commit": args.before,
        "horizons": {},
    }
    for h in (int(v) for v in args.horizons.split(",")):
        rows = [closed_loops(plant, plan, road, h, before, with_dompc, n_steps) for _ in range(args.repeats)]
        summ = summarise(rows)
        e_i, e_f = summ["ipopt"]["battery_energy_wh"], summ["fatrop"]["battery_energy_wh"]
        summ["fatrop_vs_ipopt_energy_pct"] = 100.0 * (e_f / e_i - 1.0)
        summ["auto_vs_ipopt_energy_pct"] = 100.0 * (summ["auto"]["battery_energy_wh"] / e_i - 1.0)
        summ["first_step"] = first_step_agreement(plant, plan, road, h, with_dompc)
        out["horizons"][str(h)] = summ
        print(f"\nH = {h}: {n_steps} steps x {args.repeats} repeats, interleaved")
        print(
            f"  {'controller':13s} {'median ms':>9s} {'p95 ms':>8s} {'x fatrop':>8s} {'iter':>5s} {'fail':>4s} "
            f"{'energy Wh':>10s} {'viol':>4s}"
        )
        for k, m in summ.items():
            if not isinstance(m, dict) or "median_ms" not in m:
                continue
            print(
                f"  {k:13s} {m['median_ms']:9.2f} {m['p95_ms']:8.2f} {m['median_vs_fatrop']:8.2f} "
                f"{m['mean_iterations']:5.1f} {m['failed_steps']:4d} {m['battery_energy_wh']:10.3f} "
                f"{m['band_violations']:4d}"
            )
        print(
            f"  auto: {summ['auto']['ipopt_fallback_steps']} steps solved by IPOPT, energy vs IPOPT "
            f"{summ['auto_vs_ipopt_energy_pct']:+.4f} %"
        )
        print(
            f"  FATROP vs IPOPT closed-loop energy {summ['fatrop_vs_ipopt_energy_pct']:+.4f} %; first step "
            + ", ".join(f"{k} {v:.2f} N" for k, v in summ["first_step"].items())
        )
    targets = {}
    for h, summ in out["horizons"].items():
        t = {
            "fatrop_vs_ipopt_energy_pct": {
                "value": summ["fatrop_vs_ipopt_energy_pct"],
                "target": "|x| <= 0.05",
                "met": abs(summ["fatrop_vs_ipopt_energy_pct"]) <= 0.05,
            },
            "auto_vs_ipopt_energy_pct": {
                "value": summ["auto_vs_ipopt_energy_pct"],
                "target": "|x| <= 0.05",
                "met": abs(summ["auto_vs_ipopt_energy_pct"]) <= 0.05,
            },
        }
        r = summ["auto"]["median_ms"] / summ["ipopt"]["median_ms"]
        t["auto_vs_ipopt_median"] = {"value": r, "target": "< 1", "met": r < 1.0}
        if "ipopt_before" in summ:
            r = summ["fatrop"]["median_ms"] / summ["ipopt_before"]["median_ms"]
            t["fatrop_vs_ipopt_before"] = {"value": r, "target": "<= 0.5", "met": r <= 0.5}
        if "do_mpc" in summ:
            r = summ["do_mpc"]["median_ms"] / summ["fatrop"]["median_ms"]
            t["do_mpc_vs_fatrop"] = {"value": r, "target": ">= 3", "met": r >= 3.0}
        targets[h] = t
    out["targets"] = targets
    print("\n== targets ==")
    for h, t in targets.items():
        for k, v in t.items():
            print(f"H = {h:3s} {k:28s} {v['value']:8.3f}  target {v['target']:12s} {'met' if v['met'] else 'NOT met'}")
    print("\nQP controllers beside their bare solvers on the same QP:")
    out["qp"] = qp_peers([int(v) for v in args.horizons.split(",")], args.duration)
    write_json(args.results or OUT, out)
    print(f"saved {args.results or OUT}")


if __name__ == "__main__":
    main()
