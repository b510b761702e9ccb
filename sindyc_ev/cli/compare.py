"""``sindyc-ev compare``: several low-level controllers on the same plan and road."""

from __future__ import annotations

import argparse

from sindyc_ev.cli._common import print_line, show_progress
from sindyc_ev.cli.mpc import add_scenario_args, health_of, report_failures, scenario_of, write_runs

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="several low-level controllers on the same scenario",
        description="Run several controllers on the same plan and road; write comparison.md, "
        "comparison.json, closed_loop.png (every controller on one axis, thesis "
        "Figs. 45–48) and one folder per controller.",
    )
    p.add_argument(
        "--controllers",
        default="nmpc,qp,qp-osqp,ltv",
        help="comma-separated registered controllers (default nmpc,qp,qp-osqp,ltv)",
    )
    add_scenario_args(p)
    p.set_defaults(func=run)


def _audit_section(tmp, plant, plan, road, runs) -> str:
    """``energy_audit.png`` and the energy table (cycle driven exactly, plan, each healthy controller)."""
    from sindyc_ev.ev.baseline import drive_cycle_exactly
    from sindyc_ev.ev.energy import AUDIT_KEYS, audit_or_none, audit_reading
    from sindyc_ev.ev.plots.closed_loop import plot_energy_audit
    from sindyc_ev.simulation import simulate

    traj = plan.to_trajectory()
    x0 = traj.states[0]
    audits = {
        "cycle driven exactly": audit_or_none(plant, drive_cycle_exactly(plant, road.cycle, x0).to_trajectory()),
        "plan": audit_or_none(plant, simulate(plant, traj.time_s, x0, traj.inputs, check_power=False)),
    }
    audits.update(
        {r.controller: r.result.metrics.get("energy_audit_wh") for r in runs if r.result.metrics["health"]["ok"]}
    )
    audits = {k: v for k, v in audits.items() if v is not None}
    if len(audits) < 2:
        return ""
    plot_energy_audit(audits, tmp / "energy_audit.png", title=f"Where the battery energy goes on {road.name}")
    lines = [
        "",
        "## Where the energy goes (Wh, on the plant)",
        "",
        "| part | " + " | ".join(audits) + " |",
        "|---|" + "---:|" * len(audits),
    ]
    for key in AUDIT_KEYS[1:] + ("battery",):
        lines.append(f"| {key} | " + " | ".join(f"{a[key]:.1f}" for a in audits.values()) + " |")
    if "cycle driven exactly" in audits and "plan" in audits:
        lines += ["", audit_reading(audits["cycle driven exactly"], audits["plan"], run_label="The plan")]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.control.registry import controller_names
    from sindyc_ev.ev.experiments import run_controllers
    from sindyc_ev.ev.report import comparison_markdown
    from sindyc_ev.io import atomic_write_text, run_folder, write_json

    names = controller_names(args.controllers)
    plant, plan, road, settings, noise = scenario_of(args)
    runs = run_controllers(
        names,
        plant,
        plan,
        road,
        settings=settings,
        seed=args.seed,
        quick=args.quick,
        progress=show_progress(args),
        noise_std=noise,
        noise_seed=args.noise_seed,
        health=health_of(args),
        step_budget_s=args.step_budget,
    )
    with run_folder(args.out, force=args.force) as tmp:
        rows = write_runs(tmp, runs, plan, road, f"low level vs high level on {road.name} ({plant.name})", True, plant)
        md = comparison_markdown(rows) + _audit_section(tmp, plant, plan, road, runs)
        atomic_write_text(
            tmp / "comparison.md",
            f"# Low-level controllers on {road.name}\n\n"
            f"High-level plan: {plan.battery_energy_wh:.1f} Wh ({plan.status}).\n\n{md}",
        )
        write_json(
            tmp / "comparison.json", {"road": road.name, "model": plant.name, "plan": plan.metrics(), "rows": rows}
        )
    print(md, end="")
    print_line(
        f"wrote {args.out}/comparison.md, comparison.json, closed_loop.png, energy_audit.png and one folder "
        "per controller"
    )
    return report_failures("compare", runs)
