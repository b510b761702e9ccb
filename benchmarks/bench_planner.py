"""Planner benchmark: wall time, energy saving vs the exact cycle, gap to the DP global optimum.

Run ``.venv/bin/python benchmarks/bench_planner.py`` (about 3 minutes on 2 cores); prints a
table and saves ``benchmarks/results/planner.json`` (``--results PATH``: elsewhere, e.g. for a
smoke run with ``--quick --repeats 1``). The headline cases cover every registered vehicle
system (``SYSTEMS.names("vehicle")``). Targets (issue #4): FTP-75 general ``energy`` median
solve < 2 s, thermal < 10 s, saving >= 10 %, |gap to DP| <= 0.5 %.

The overhead section (``--only overhead``: that section alone, saved to
``benchmarks/results/planner_overhead.json``) times ``plan()`` on FTP-75 and IPOPT's own share
of it, today's planner beside the one of ``--before`` (loaded from ``git show`` under another
module name), alternating in one process with BLAS threads pinned to 1. Targets (issue 16):
``plan()`` <= 0.75 x before, IPOPT's share >= 85 %, the energy unchanged (1e-6 relative).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import casadi
import numpy as np
from _before import control_module_at  # benchmarks/_before.py (this script's folder is on sys.path)

from sindyc_ev.ev.baseline import drive_cycle_exactly
from sindyc_ev.ev.cycles import CYCLE_NAMES, load_cycle
from sindyc_ev.ev.dp_reference import dp_energy_reference
from sindyc_ev.ev.planner import Planner
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.io import write_json
from sindyc_ev.simulation import simulate
from sindyc_ev.systems import SYSTEMS, make_system

OUT = Path(__file__).resolve().parent / "results" / "planner.json"
OUT_OVERHEAD = Path(__file__).resolve().parent / "results" / "planner_overhead.json"
ROOT = Path(__file__).resolve().parents[1]
#: The branch's starting commit (the planner before issue 16's work).
BEFORE = "9774bda"
#: Models of the every-cycle study (a chosen subset of SYSTEMS.names("vehicle")).
CYCLE_STUDY_MODELS = ("general", "thermal")


def timed_plans(model, cycle, settings, repeats):
    t0 = time.perf_counter()
    planner = Planner(model, cycle, settings)
    build = time.perf_counter() - t0
    results, walls = [], []
    for _ in range(repeats):
        t1 = time.perf_counter()
        results.append(planner.plan(model.default_x0()))
        walls.append(time.perf_counter() - t1)
    return planner, results, build, walls


def case(model_name, cycle_name, settings=None, repeats=1, head=None):
    model = make_system(model_name)
    cycle = load_cycle(cycle_name)
    if head:
        cycle = cycle.head(head)
    settings = settings or PlannerSettings()
    planner, results, build, walls = timed_plans(model, cycle, settings, repeats)
    r = results[-1]
    base = drive_cycle_exactly(model, cycle, model.default_x0())
    replay = simulate(model, r.time_s, model.default_x0(), r.inputs, check_power=False)
    e_replay = model.battery_energy_wh(replay.states)
    row = {
        "cycle": cycle.name,
        "model": model_name,
        "objective": settings.objective,
        "discretisation": settings.discretisation,
        "complementarity": settings.complementarity,
        "steps": len(cycle) - 1,
        "status": r.status,
        "iterations": r.iterations,
        "solve_time_s_median": statistics.median(x.solve_time_s for x in results),
        "plan_wall_s_median": statistics.median(walls),
        "solve_times_s": [x.solve_time_s for x in results],
        "build_time_s": build,
        "battery_energy_wh": r.battery_energy_wh,
        "baseline_energy_wh": base.battery_energy_wh,
        "saving_pct": 100 * (base.battery_energy_wh - r.battery_energy_wh) / base.battery_energy_wh,
        "resimulated_energy_wh": e_replay,
        "resimulated_saving_pct": 100 * (base.battery_energy_wh - e_replay) / base.battery_energy_wh,
        "energy_resim_rel_diff_pct": 100 * (e_replay - r.battery_energy_wh) / abs(r.battery_energy_wh),
        "distance_m": r.distance_m,
        "resimulated_distance_m": float(replay.states[-1, 0]),
        "max_speed_diff_resim_mps": float(np.max(np.abs(replay.states[:, 1] - r.states[:, 1]))),
        "complementarity_max_n": r.complementarity_max_n,
        "max_band_violation_mps": float(
            max(np.max(r.band_lower_mps - r.states[:, 1]), np.max(r.states[:, 1] - r.band_upper_mps), 0.0)
        ),
    }
    return row, r


def _module_at(commit: str, module: str, rename: dict | None = None):
    """``sindyc_ev.control.<module>`` at ``commit``, importable as ``sindyc_ev.control._before_<module>``."""
    return control_module_at(commit, module, rename)


def overhead_before_after(commit: str, repeats: int) -> dict:
    """plan() on FTP-75 (general, energy) and IPOPT's share, before and now, alternating."""
    from threadpoolctl import threadpool_limits

    from sindyc_ev.ev import planner as now

    threadpool_limits(1)
    _module_at(commit, "transcription")
    before = _module_at(commit, "planner", {"from .transcription import": "from ._before_transcription import"})
    model, cycle = make_system("general"), load_cycle("ftp75")
    x0 = model.default_x0()
    planners = {"before": before.Planner(model, cycle), "now": now.Planner(model, cycle)}
    walls = {k: [] for k in planners}
    ipopt = {k: [] for k in planners}
    results = {}
    for _ in range(repeats):
        for k, p in planners.items():
            t0 = time.perf_counter()
            r = p.plan(x0)
            walls[k].append(time.perf_counter() - t0)
            ipopt[k].append(r.solve_time_s)
            results[k] = r
    out = {"commit_before": commit, "repeats": repeats, "sindyc_ev_now": now.__file__}
    for k in planners:
        w, s = statistics.median(walls[k]), statistics.median(ipopt[k])
        out[k] = {
            "plan_wall_s_median": w,
            "ipopt_s_median": s,
            "ipopt_share_median": statistics.median(a / b for a, b in zip(ipopt[k], walls[k])),
            "outside_ipopt_s_median": statistics.median(b - a for a, b in zip(ipopt[k], walls[k])),
            "plan_wall_s": walls[k],
            "battery_energy_wh": results[k].battery_energy_wh,
            "iterations": results[k].iterations,
        }
    e0, e1 = out["before"]["battery_energy_wh"], out["now"]["battery_energy_wh"]
    ratio = out["now"]["plan_wall_s_median"] / out["before"]["plan_wall_s_median"]
    out["energy_rel_diff"] = abs(e1 / e0 - 1.0)
    out["states_max_abs_diff"] = float(np.max(np.abs(results["now"].states - results["before"].states)))
    out["targets"] = {
        "plan_wall_vs_before": {"value": ratio, "target": "<= 0.75", "met": ratio <= 0.75},
        "ipopt_share": {
            "value": out["now"]["ipopt_share_median"],
            "target": ">= 0.85",
            "met": out["now"]["ipopt_share_median"] >= 0.85,
        },
        "energy_rel_diff": {
            "value": out["energy_rel_diff"],
            "target": "<= 1e-6",
            "met": out["energy_rel_diff"] <= 1e-6,
        },
    }
    for k in planners:
        m = out[k]
        print(
            f"{k:7s} plan() {m['plan_wall_s_median']:.3f} s, IPOPT {m['ipopt_s_median']:.3f} s "
            f"({100 * m['ipopt_share_median']:.1f} %), outside IPOPT {m['outside_ipopt_s_median']:.3f} s, "
            f"{m['iterations']} it, E = {m['battery_energy_wh']:.6f} Wh"
        )
    for k, v in out["targets"].items():
        print(f"{k:22s} {v['value']:.4g}  target {v['target']:8s} {'met' if v['met'] else 'NOT met'}")
    return out


def failed_row(model_name, cycle_name, settings, head, exc, wall):
    return {
        "cycle": f"{cycle_name}[:{head}]" if head else cycle_name,
        "model": model_name,
        "objective": settings.objective,
        "discretisation": settings.discretisation,
        "complementarity": settings.complementarity,
        "status": getattr(exc, "status", None),
        "error": f"{type(exc).__name__}: {exc}",
        "wall_s": wall,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="skip the slow studies")
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="where to save the JSON results (default: benchmarks/results/planner.json, "
        "planner_overhead.json with --only overhead)",
    )
    ap.add_argument("--only", choices=("overhead",), default=None, help="run one section only")
    ap.add_argument("--before", default=BEFORE, help=f"commit of the planner before (default {BEFORE})")
    ap.add_argument("--overhead-repeats", type=int, default=7)
    args = ap.parse_args(argv)
    out = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "casadi": casadi.__version__,
            "python": platform.python_version(),
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    print("== plan() overhead, FTP-75 general energy: before and now, alternating ==")
    out["overhead"] = overhead_before_after(args.before, args.overhead_repeats)
    if args.only == "overhead":
        path = args.results or OUT_OVERHEAD
        write_json(path, out)
        print(f"saved {path}")
        return
    args.results = args.results or OUT

    print("== FTP-75 headline cases ==")
    head_rows = []
    head_repeats = {"general": args.repeats, "thermal": max(3, args.repeats // 2)}
    for model_name in SYSTEMS.names("vehicle"):
        reps = head_repeats.get(model_name, 1)
        for objective in ("energy", "thesis"):
            row, r = case(
                model_name, "ftp75", PlannerSettings(objective=objective), repeats=reps if objective == "energy" else 1
            )
            head_rows.append(row)
            print(
                f"{model_name:14s} {objective:7s} {row['status']:16s} it={row['iterations']:4d} "
                f"solve={row['solve_time_s_median']:.2f}s build={row['build_time_s']:.2f}s "
                f"E={row['battery_energy_wh']:.1f} Wh base={row['baseline_energy_wh']:.1f} Wh "
                f"saving={row['saving_pct']:.2f}% resim={row['resimulated_energy_wh']:.1f} Wh"
            )
            if model_name == "general" and objective == "energy":
                general_plan = r
    out["ftp75"] = head_rows

    print("== DP global reference, FTP-75, general, energy ==")
    model = make_system("general")
    cycle = load_cycle("ftp75")
    dp_rows = []
    for n in (31, 61, 91):
        d = dp_energy_reference(model, cycle, n_speeds=n)
        gap_obj = 100 * (general_plan.objective_value - d.objective_wh) / d.objective_wh
        gap_e = 100 * (general_plan.battery_energy_wh - d.battery_energy_wh) / d.battery_energy_wh
        dp_rows.append(
            {
                "n_speeds": n,
                "grid_step_mps": 3.0 / (n - 1),
                "dp_energy_wh": d.battery_energy_wh,
                "dp_objective_wh": d.objective_wh,
                "dp_distance_m": float(d.distance_m[-1]),
                "feasible": d.feasible,
                "dp_time_s": d.solve_time_s,
                "ipopt_objective_wh": general_plan.objective_value,
                "ipopt_energy_wh": general_plan.battery_energy_wh,
                "gap_objective_pct": gap_obj,
                "gap_energy_pct": gap_e,
            }
        )
        print(
            f"n={n:3d} DP E={d.battery_energy_wh:.2f} Wh J={d.objective_wh:.2f} "
            f"IPOPT J={general_plan.objective_value:.2f}  gap={gap_obj:+.3f}% (energy {gap_e:+.3f}%)"
            f" t={d.solve_time_s:.1f}s"
        )
    out["dp_gap"] = dp_rows

    print("== every shipped cycle, general and thermal, energy ==")
    cyc_rows = []
    for name in CYCLE_NAMES:
        for model_name in CYCLE_STUDY_MODELS:
            row, r = case(model_name, name)
            gap = ""
            if model_name == "general":
                d = dp_energy_reference(model, load_cycle(name), n_speeds=61)
                row["dp61_objective_wh"] = d.objective_wh
                row["dp61_feasible"] = d.feasible
                row["gap_to_dp61_pct"] = 100 * (r.objective_value - d.objective_wh) / d.objective_wh
                gap = f" gap to DP(61)={row['gap_to_dp61_pct']:+.3f}% (feasible={d.feasible})"
            cyc_rows.append(row)
            print(
                f"{name:7s} {model_name:8s} {row['status']:16s} it={row['iterations']:4d} "
                f"solve={row['solve_time_s_median']:.2f}s saving={row['saving_pct']:.2f}% "
                f"resim diff={row['energy_resim_rel_diff_pct']:+.3f}%{gap}"
            )
    out["cycles"] = cyc_rows

    print("== discretisation study, FTP-75 general energy ==")
    disc_rows = []
    for disc in ("midpoint", "trapezoidal", "euler") + (() if args.quick else ("rk4",)):
        try:
            row, _ = case("general", "ftp75", PlannerSettings(discretisation=disc, complementarity_tol_n=1e9))
        except Exception as exc:  # noqa: BLE001 - a study records failures
            disc_rows.append(failed_row("general", "ftp75", PlannerSettings(discretisation=disc), None, exc, None))
            print(disc, "failed:", exc)
            continue
        disc_rows.append(row)
        print(
            f"{disc:12s} it={row['iterations']:4d} solve={row['solve_time_s_median']:.2f}s "
            f"build={row['build_time_s']:.1f}s plan E={row['battery_energy_wh']:.1f} Wh "
            f"re-simulated E={row['resimulated_energy_wh']:.1f} Wh "
            f"({row['energy_resim_rel_diff_pct']:+.2f}%) comp={row['complementarity_max_n']:.0f} N"
        )
    out["discretisation"] = disc_rows

    print("== complementarity study, FTP-75 first 600 s and full, general energy ==")
    comp_rows = []
    for head in (600, None):
        for mode in ("none", "penalty", "relaxed", "exact"):
            s = PlannerSettings(complementarity=mode, max_wall_time_s=120.0 if head else 300.0)
            if args.quick and mode == "exact" and head is None:
                continue
            t0 = time.perf_counter()
            try:
                row, _ = case("general", "ftp75", s, head=head)
            except Exception as exc:  # noqa: BLE001 - a study records failures
                comp_rows.append(failed_row("general", "ftp75", s, head, exc, time.perf_counter() - t0))
                print(head, mode, "failed:", type(exc).__name__, getattr(exc, "status", ""))
                continue
            comp_rows.append(row)
            print(
                f"{str(head):5s} {mode:8s} {row['status']:16s} it={row['iterations']:5d} "
                f"solve={row['solve_time_s_median']:.2f}s E={row['battery_energy_wh']:.2f} Wh "
                f"comp={row['complementarity_max_n']:.2e} N"
            )
    out["complementarity"] = comp_rows

    print("== force regulariser sweep, FTP-75 general energy ==")
    reg_rows = []
    for reg in (1e-5, 1e-4, 1e-3, 1e-2):
        row, _ = case("general", "ftp75", PlannerSettings(force_regularisation_wh_per_kn2s=reg))
        row["force_regularisation_wh_per_kn2s"] = reg
        reg_rows.append(row)
        print(
            f"reg={reg:.0e} it={row['iterations']:4d} solve={row['solve_time_s_median']:.2f}s "
            f"E={row['battery_energy_wh']:.2f} Wh saving={row['saving_pct']:.2f}%"
        )
    out["regulariser"] = reg_rows

    g = next(r for r in head_rows if r["model"] == "general" and r["objective"] == "energy")
    t = next(r for r in head_rows if r["model"] == "thermal" and r["objective"] == "energy")
    best_gap = dp_rows[-1]["gap_objective_pct"]
    out["targets"] = {
        "general_solve_median_s": {
            "value": g["solve_time_s_median"],
            "target": "< 2",
            "met": g["solve_time_s_median"] < 2.0,
        },
        "thermal_solve_median_s": {
            "value": t["solve_time_s_median"],
            "target": "< 10",
            "met": t["solve_time_s_median"] < 10.0,
        },
        "saving_pct": {"value": g["saving_pct"], "target": ">= 10", "met": g["saving_pct"] >= 10.0},
        "gap_to_dp_pct": {"value": best_gap, "target": "|gap| <= 0.5", "met": abs(best_gap) <= 0.5},
    }
    print("== targets ==")
    for k, v in out["targets"].items():
        print(f"{k:26s} {v['value']:+9.3f}  target {v['target']:12s} {'met' if v['met'] else 'NOT met'}")
    write_json(args.results, out)
    print(f"saved {args.results}")


if __name__ == "__main__":
    main()
