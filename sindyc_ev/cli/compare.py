"""``sindyc-ev compare``: several low-level controllers on the same plan and road."""

from __future__ import annotations

import argparse

from ._common import print_line, show_progress
from .mpc import add_scenario_args, scenario_of, write_runs

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("compare", help="several low-level controllers on the same scenario",
                       description="Run several controllers on the same plan and road; write comparison.md, "
                                   "comparison.json, closed_loop.png (every controller on one axis, thesis "
                                   "Figs. 45–48) and one folder per controller.")
    p.add_argument("--controllers", default="nmpc,qp,qp-osqp,ltv",
                   help="comma-separated registered controllers (default nmpc,qp,qp-osqp,ltv)")
    add_scenario_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..control.registry import controller_names
    from ..experiments import run_controllers
    from ..io import atomic_write_text, run_folder, write_json
    from ..report import comparison_markdown

    names = controller_names(args.controllers)
    plant, plan, road, settings, noise = scenario_of(args)
    runs = run_controllers(names, plant, plan, road, settings=settings, seed=args.seed, quick=args.quick,
                           progress=show_progress(args), noise_std=noise, noise_seed=args.noise_seed)
    with run_folder(args.out, force=args.force) as tmp:
        rows = write_runs(tmp, runs, plan, road, f"low level vs high level on {road.name} ({plant.name})", True,
                          plant)
        md = comparison_markdown(rows)
        atomic_write_text(tmp / "comparison.md", f"# Low-level controllers on {road.name}\n\n"
                          f"High-level plan: {plan.battery_energy_wh:.1f} Wh ({plan.status}).\n\n{md}")
        write_json(tmp / "comparison.json", {"road": road.name, "model": plant.name, "plan": plan.metrics(),
                                             "rows": rows})
    print(md, end="")
    print_line(f"wrote {args.out}/comparison.md, comparison.json, closed_loop.png and one folder per controller")
    return 0
