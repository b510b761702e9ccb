"""Stop handling and the energy audit on every shipped cycle (issue 15, items 1 and 2).

Run::

    .venv/bin/python benchmarks/bench_stops.py [--cycles ftp75,udds,...] [--results PATH]

For each shipped cycle and both stop handlings (``PlannerSettings.stops``: ``creep``, the
thesis's band, the car may roll at up to 1.5 m/s through a stop; ``hold``, v = 0 wherever the
cycle stands still) on the general model: the plan's battery energy and its saving against
driving the cycle exactly, the dynamic-programming reference (61 speeds across the band) and the
planner's gap to it, and the energy audit (``sindyc_ev.ev.energy``) of the cycle driven
exactly and of each plan (its inputs replayed on the plant), with the audit's residual. Prints
the table and writes ``benchmarks/results/stops.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_identification_noise import _git_commit, _versions  # noqa: E402

from sindyc_ev.ev.baseline import drive_cycle_exactly  # noqa: E402
from sindyc_ev.ev.cycles import CYCLE_NAMES, load_cycle  # noqa: E402
from sindyc_ev.ev.dp_reference import dp_energy_reference  # noqa: E402
from sindyc_ev.ev.energy import AUDIT_KEYS, energy_audit  # noqa: E402
from sindyc_ev.ev.models import make_model  # noqa: E402
from sindyc_ev.ev.planner import Planner
from sindyc_ev.ev.planner_settings import PlannerSettings  # noqa: E402
from sindyc_ev.io import write_json  # noqa: E402
from sindyc_ev.simulation import simulate  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "stops.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", default=",".join(CYCLE_NAMES))
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    model = make_model("general")
    x0 = model.default_x0()
    rows = []
    print(
        f"{'cycle':8s}{'stops':7s}{'baseline Wh':>12s}{'plan Wh':>10s}{'saving %':>9s}{'DP Wh':>10s}"
        f"{'gap %':>8s}{'plan s':>7s}{'audit res %':>12s}"
    )
    for name in args.cycles.split(","):
        cycle = load_cycle(name)
        base = drive_cycle_exactly(model, cycle, x0)
        base_audit = energy_audit(model, base.to_trajectory())
        for stops in ("creep", "hold"):
            st = PlannerSettings(stops=stops)
            t0 = time.perf_counter()
            plan = Planner(model, cycle, st).plan(x0)
            plan_s = time.perf_counter() - t0
            dp = dp_energy_reference(model, cycle, x0, settings=st)
            replay = simulate(model, plan.time_s, x0, plan.inputs, check_power=False)
            audit = energy_audit(model, replay)
            saving = 100.0 * (base.battery_energy_wh - plan.battery_energy_wh) / base.battery_energy_wh
            gap = 100.0 * (plan.battery_energy_wh / dp.battery_energy_wh - 1.0)
            rows.append(
                {
                    "cycle": name,
                    "stops": stops,
                    "baseline_wh": base.battery_energy_wh,
                    "plan_wh": plan.battery_energy_wh,
                    "saving_pct": saving,
                    "plan_status": plan.status,
                    "plan_iterations": plan.iterations,
                    "plan_time_s": plan_s,
                    "dp_wh": dp.battery_energy_wh,
                    "dp_feasible": dp.feasible,
                    "gap_to_dp_pct": gap,
                    "baseline_audit_wh": {k: base_audit[k] for k in AUDIT_KEYS + ("residual_pct",)},
                    "plan_audit_wh": {k: audit[k] for k in AUDIT_KEYS + ("residual_pct",)},
                }
            )
            print(
                f"{name:8s}{stops:7s}{base.battery_energy_wh:12.1f}{plan.battery_energy_wh:10.2f}{saving:9.2f}"
                f"{dp.battery_energy_wh:10.2f}{gap:+8.3f}{plan_s:7.1f}{audit['residual_pct']:12.1e}",
                flush=True,
            )
    write_json(
        args.results,
        {"rows": rows, "model": "general", "dp_n_speeds": 61, "packages": _versions(), "git_commit": _git_commit()},
    )
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
