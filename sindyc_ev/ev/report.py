"""The study report: ``report.md`` and a self-contained ``report.html``, rendered from ``summary.json``.

The report computes nothing: every number it shows is read from ``summary.json``
(which :func:`sindyc_ev.ev.study.run_study` fills with the dictionaries the stages
wrote), formatted, and placed next to the figures of the run folder. The Markdown
links the PNG files; the HTML embeds them as base64, so it can be mailed alone.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

__all__ = [
    "build_blocks",
    "render_markdown",
    "render_html",
    "write_report",
    "TABLE_COLUMNS",
    "comparison_table",
    "comparison_markdown",
    "energy_cell",
    "row_failed",
    "saving_text",
]

#: Columns of the controller comparison table: (key in metrics, header, format).
TABLE_COLUMNS = (
    ("controller", "controller", "{}"),
    ("prediction_model", "prediction model", "{}"),
    ("battery_energy_wh", "energy [Wh]", "{:.1f}"),
    ("energy_vs_plan_pct", "vs plan [%]", "{:+.2f}"),
    ("final_distance_error_m", "distance error [m]", "{:+.2f}"),
    ("band_violations", "band violations", "{}"),
    ("max_band_violation_mps", "max violation [m/s]", "{:.3f}"),
    ("fallback_steps", "fallbacks", "{}"),
    ("step_median_ms", "step median [ms]", "{:.2f}"),
    ("step_p95_ms", "step p95 [ms]", "{:.2f}"),
    ("total_wall_s", "total [s]", "{:.1f}"),
    ("status", "status", "{}"),
)
#: Columns that read like a result; a failed run shows "FAILED" there instead of a number.
_RESULT_COLUMNS = ("battery_energy_wh", "energy_vs_plan_pct")


def comparison_table(runs) -> list[dict]:
    """One row per closed-loop run (:class:`~sindyc_ev.ev.experiments.LowLevelRun`) with the
    columns of :data:`TABLE_COLUMNS`."""
    rows = []
    for r in runs:
        m = r.result.metrics
        row = {k: m.get(k) for k, _, _ in TABLE_COLUMNS}
        row["controller"] = r.controller
        row["step_median_ms"] = m["step_time_ms"]["median"]
        row["step_p95_ms"] = m["step_time_ms"]["p95"]
        health = m.get("health") or {"ok": True, "reasons": []}
        row["status"] = "ok" if health["ok"] else "FAILED"
        row["failure"] = "; ".join(health["reasons"]) or None
        rows.append(row)
    return rows


def saving_text(plan_metrics: dict) -> str:
    """``"11.1 % saved"``, or why no saving is given (a near-zero or non-finite baseline)."""
    if plan_metrics.get("saving_pct") is None:
        return f"no saving given: {plan_metrics.get('saving_note', 'no reference')}"
    return f"{plan_metrics['saving_pct']:.1f} % saved"


def row_failed(row: dict) -> bool:
    """The comparison row of a failed run (see :mod:`sindyc_ev.health`)."""
    return row.get("status") == "FAILED"


def energy_cell(row: dict) -> str:
    """``"1716.5 (+0.41 %)"``, ``"1716.5 (– : near-zero plan)"`` or ``"FAILED (reason)"``."""
    if row_failed(row):
        return f"FAILED ({row.get('failure') or 'see metrics.json'})"
    pct = row.get("energy_vs_plan_pct")
    return f"{row['battery_energy_wh']:.1f} ({'–' if pct is None else f'{pct:+.2f} %'})"


def comparison_markdown(rows) -> str:
    """The comparison table in Markdown."""
    head = "| " + " | ".join(h for _, h, _ in TABLE_COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in TABLE_COLUMNS) + "|"
    lines = [head, sep]
    failures = []
    for row in rows:
        cells = [
            (
                "FAILED"
                if row_failed(row) and k in _RESULT_COLUMNS
                else fmt.format(row[k])
                if row.get(k) is not None
                else "–"
            )
            for k, _, fmt in TABLE_COLUMNS
        ]
        lines.append("| " + " | ".join(cells) + " |")
        if row_failed(row):
            failures.append(f"- **{row['controller']} FAILED**: {row.get('failure')}")
    return "\n".join(lines) + "\n" + ("\n" + "\n".join(failures) + "\n" if failures else "")


_STATE_LABELS = {"v_mps": "speed v", "soc_pct": "SOC", "temp_c": "temperature T"}


def _fmt(value, spec: str = "{}") -> str:
    return "–" if value is None else spec.format(value)


#: Rows of the identification table after the surrogates: (summary key, label).
_REFERENCE_ROWS = (
    ("jacobian", "Jacobian linearisation"),
    ("dmdc", "DMDc"),
    ("persistence", "persistence (hold the state)"),
    ("noise_floor", "noise floor (true model, noisy data)"),
)
#: Columns of the identification table: summary keys of a library (older summaries lack the means).
_NRMSE_COLUMNS = (
    "test_window_nrmse_mean_pct",
    "test_full_nrmse_mean_pct",
    "test_window_nrmse_pct",
    "test_full_nrmse_pct",
)


def _identification_rows(libraries: dict) -> list[list[str]]:
    """Per state: the SINDyC surrogate of every library, then the baselines and the references
    (read from the first library: they do not depend on it)."""
    libs = list(libraries.items())
    if not libs:
        return []

    def cells(entry, predictor, state):
        return [_fmt(((entry.get(key) or {}).get(predictor) or {}).get(state), "{:.3f}") for key in _NRMSE_COLUMNS]

    rows = []
    first = libs[0][1]
    for state in first["test_window_nrmse_pct"]["sindyc"]:
        label = _STATE_LABELS.get(state, state)
        rows += [[label, f"SINDyC {lib}"] + cells(s, "sindyc", state) for lib, s in libs]
        rows += [[label, name] + cells(first, key, state) for key, name in _REFERENCE_ROWS]
    return rows


def _road_title(road: dict) -> str:
    if road["kind"] == "nominal":
        return f"Closed loop on the nominal road ({road['name']})"
    return f"Closed loop on a perturbed road ({road['name']})"


#: Rows of the energy-audit table: (audit key, label).
_AUDIT_ROWS = (
    ("aerodynamic", "aerodynamic drag"),
    ("rolling", "rolling resistance"),
    ("grade", "grade"),
    ("kinetic_change", "change of kinetic energy"),
    ("friction_brake", "friction brake"),
    ("regen_loss", "braking loss (1 − η)·F_brake·v"),
    ("drivetrain_loss", "drive-train losses"),
    ("joule_loss", "Joule loss R·I²"),
    ("cooling", "cooling"),
    ("battery", "**battery energy**"),
    ("residual_pct", "sum of parts − battery [%]"),
)


def _stops_sentence(stops: dict | None) -> str:
    """ " Stops: ..." — the saving with the thesis's band (creep) and with v = 0 at the stops (hold)."""
    if not stops:
        return ""
    parts = []
    for mode, text in (
        ("creep", "may creep at up to the band's half-width through the cycle's stops (the thesis's band)"),
        ("hold", "must stand still wherever the cycle does"),
    ):
        s = stops.get(mode) or {}
        value = (
            f"{s['battery_energy_wh']:.1f} Wh, {s['saving_pct']:.2f} % saved"
            if s.get("saving_pct") is not None
            else s.get("status", "not computed")
        )
        parts.append(f"when it {text}: {value}")
    return (
        f" Stop handling (this study: `{stops['configured']}`) — the plan "
        + "; ".join(parts)
        + ". Part of the creeping plan's saving is the distance it makes up at the stops."
    )


def _reference_text(road: dict) -> str:
    """What the difference panels of a road's figures subtract (older summaries: NMPC)."""
    return "the plan's" if road.get("difference_reference") == "plan" else "NMPC's (true model)"


def _closed_loop_caption(road: dict, thermal: bool) -> str:
    ref = _reference_text(road)
    return (
        f"Low level against high level on {road['name']}: speed in the road band with the cycle and the "
        f"plan; speed minus {ref}; net force; cumulative battery energy minus {ref}; SOC"
        + ("; battery temperature" if thermal else "")
        + ". Each controller keeps one colour, dash and "
        "marker: runs that lie on top of each other in the speed panel separate in the difference panels."
    )


def _zoom_caption(road: dict) -> str:
    windows = "; ".join(f"{w['label']} ({w['start_s']:g}–{w['end_s']:g} s)" for w in road.get("zoom_windows") or [])
    return (
        f"Windows of {road['name']} seen closely, chosen from the cycle — {windows}: speed in the road band "
        f"with the cycle, the plan and every controller; speed minus {_reference_text(road)}; net force."
    )


def _energy_comparison_blocks(comparison: dict | None) -> list[tuple]:
    """The bar chart of every controller's battery energy on every road."""
    if not comparison:
        return []
    return [
        (
            "figure",
            comparison["figure"],
            "Battery energy of every controller on every road (one colour per controller; hatched: perturbed "
            "roads), with the high-level plan (dashed) and the cycle driven exactly (dotted) as references; right: "
            "each run's energy minus the plan's. A failed run is drawn hollow and marked FAILED.",
        )
    ]


def _energy_audit_blocks(audit: dict | None, comparison: dict | None = None) -> list[tuple]:
    """The energy section: the bars of every controller's energy, the audit's table (parts × runs),
    the reading, the stacked bars."""
    if not audit and not comparison:
        return []
    blocks = [("h2", "Where the energy goes")] + _energy_comparison_blocks(comparison)
    if not audit:
        return blocks
    runs = audit["runs"]
    rows = [
        [label] + [_fmt(r.get(key), "{:.3e}" if key == "residual_pct" else "{:.1f}") for r in runs.values()]
        for key, label in _AUDIT_ROWS
    ]
    return blocks + [
        (
            "p",
            "Battery energy of each run split into the work against each resistance and every loss, "
            "integrated on the plant from the model's own equations (`sindyc_ev.ev.energy`); "
            "the parts add up to the battery energy (last row). " + audit["reading"],
        ),
        ("table", ["part [Wh]"] + list(runs), rows, [False] + [True] * len(runs)),
        ("figure", audit["figure"], "Where the battery energy goes: stacked parts per run, the battery energy marked."),
    ]


def build_blocks(summary: dict) -> list[tuple]:
    """The report as a list of blocks ``(kind, ...)``: ``h1``/``h2``/``p``/``table``/``figure``/``code``.

    ``table`` blocks are ``("table", headers, rows, numeric)`` with formatted cells;
    ``figure`` blocks are ``("figure", relative_path, caption)``.
    """
    cyc, plan, ident = summary["cycle"], summary["plan"], summary["identification"]
    timing = summary["timing_s"]
    b: list[tuple] = []
    b.append(("h1", f"sindyc-ev study: {summary['model']} model on {cyc['name']}"))
    run_kind = "quick run" if summary["quick"] else "full run"
    b.append(
        (
            "p",
            f"{run_kind.capitalize()} of {summary['created_utc']}: {cyc['duration_s']:.0f} s of "
            f"{cyc['name']} ({cyc['distance_m']:.0f} m), the study's stages took "
            f"{timing['total']:.1f} s in all. Battery power reading: {summary['power_reading']}.",
        )
    )
    saving = (
        "(no saving is given: " + plan.get("saving_note", "no reference") + ")"
        if plan.get("saving_pct") is None
        else f"**{plan['saving_pct']:.2f} % less** than"
    )
    b.append(
        (
            "p",
            f"**High-level plan** (IPOPT over the whole trip): {plan['battery_energy_wh']:.1f} Wh "
            f"of battery energy, {saving} driving the cycle "
            f"exactly ({plan['baseline_energy_wh']:.1f} Wh)." + _stops_sentence(plan.get("stops")),
        )
    )
    roads = summary["roads"]
    thermal = str(summary.get("model", "")).startswith("thermal")  # the models with a battery temperature
    names = [r["controller"] for r in roads[0]["rows"]]
    overview = []
    for name in names:
        cells = [name, next(r["prediction_model"] for r in roads[0]["rows"] if r["controller"] == name)]
        for road in roads:
            row = next(r for r in road["rows"] if r["controller"] == name)
            cells.append(energy_cell(row))
        overview.append(cells)
    b.append(
        ("p", "Battery energy of each low-level controller on the nonlinear plant, and its difference to the plan:")
    )
    b.append(
        (
            "table",
            ["controller", "prediction model"] + [f"{r['name']} [Wh]" for r in roads],
            overview,
            [False, False] + [True] * len(roads),
        )
    )

    # -- closed loops
    for road in summary["roads"]:
        b.append(("h2", _road_title(road)))
        if road["kind"] == "nominal":
            b.append(("p", "The road's speed band is the cycle's band, the one the plan was made for."))
        else:
            b.append(
                (
                    "p",
                    f"The traffic deviates from the cycle by at most {road['max_deviation_mps']:g} m/s "
                    f"(seed {road['seed']}); the controllers keep to this road's band while "
                    "tracking the plan made for the nominal cycle.",
                )
            )
        headers = [h for _, h, _ in TABLE_COLUMNS]
        rows = [
            [
                "FAILED" if row_failed(row) and k in _RESULT_COLUMNS else _fmt(row.get(k), fmt)
                for k, _, fmt in TABLE_COLUMNS
            ]
            for row in road["rows"]
        ]
        b.append(("table", headers, rows, [False, False] + [True] * (len(headers) - 2)))
        for row in road["rows"]:
            if row_failed(row):
                b.append(
                    (
                        "p",
                        f"**{row['controller']} FAILED** on {road['name']}: {row.get('failure')}. "
                        "Its numbers are not results (see its metrics.json).",
                    )
                )
        tol = next(iter(road["metrics"].values()))["violation_tol_mps"]
        b.append(
            (
                "p",
                f"High-level plan: {plan['battery_energy_wh']:.1f} Wh. Energy is measured on the "
                "nonlinear plant; *vs plan* compares it with the plan's energy; a band violation is "
                f"a sample more than {tol:g} m/s outside the road's band; a fallback is a step whose "
                "solve failed and which applied the shifted previous solution.",
            )
        )
        b.append(("figure", road["figure"], _closed_loop_caption(road, thermal)))
        if road.get("zoom_figure"):
            b.append(("figure", road["zoom_figure"], _zoom_caption(road)))

    b.extend(_energy_audit_blocks(summary.get("energy_audit"), summary.get("energy_comparison")))

    # -- plan
    b.append(("h2", "High-level plan"))
    b.append(
        (
            "table",
            ["quantity", "value"],
            [
                ["status", plan["status"]],
                ["IPOPT iterations", _fmt(plan["iterations"])],
                ["solve time [s]", _fmt(plan["solve_time_s"], "{:.2f}")],
                ["battery energy, plan [Wh]", _fmt(plan["battery_energy_wh"], "{:.1f}")],
                ["battery energy, cycle driven exactly [Wh]", _fmt(plan["baseline_energy_wh"], "{:.1f}")],
                ["saving [%]", _fmt(plan["saving_pct"], "{:.2f}")],
                ["distance, plan / cycle [m]", f"{plan['distance_m']:.1f} / {plan['cycle_distance_m']:.1f}"],
                ["final SOC [%]", _fmt(plan["final_soc_pct"], "{:.3f}")],
            ],
            [False, True],
        )
    )
    labels = {
        "speed_band": "speed inside the cycle's band",
        "forces": "traction and braking forces",
        "soc": "state of charge",
        "temperature": "battery temperature and cooling",
    }
    for fig in plan["figures"]:
        stem = Path(fig).stem
        b.append(("figure", fig, f"High-level plan: {labels.get(stem, stem.replace('_', ' '))}."))

    # -- identification
    b.append(("h2", "Identification of the surrogates"))
    meta = ident["dataset"]["metadata"]
    b.append(
        (
            "p",
            f"{ident['dataset']['n_samples']} training samples: {meta['n_train']} trajectories of "
            f"{meta['duration_s']:.0f} s ({meta['signal']} excitation alternating with a random-target "
            f"driver, seed {meta['seed']}). The threshold is selected on separate validation "
            f"trajectories; errors are on the test set ({', '.join(ident['test_set'])}), as NRMSE "
            f"of rollouts re-started every {ident['window_s']:g} s (the controllers' horizon) and of "
            "one free run from each trajectory's start, in % of the range each state covers in that "
            "trajectory, averaged over the test trajectories.",
        )
    )
    b.append(
        (
            "table",
            ["library", "threshold", "terms", "features", "fit time [s]"],
            [
                [
                    lib,
                    f"{s['threshold']:g}",
                    _fmt(s["nonzero_terms"]),
                    _fmt(s["n_features"]),
                    _fmt(s["fit_time_s"], "{:.2f}"),
                ]
                for lib, s in ident["libraries"].items()
            ],
            [False, True, True, True, True],
        )
    )
    b.append(
        (
            "table",
            [
                "state",
                "model",
                f"{ident['window_s']:g}-s windows [%]",
                "full run [%]",
                "windows, pooled set [%]",
                "full, pooled set [%]",
            ],
            _identification_rows(ident["libraries"]),
            [False, False, True, True, True, True],
        )
    )
    b.append(
        (
            "p",
            "The Jacobian linearisation (of the true model at cruise) and DMDc (least squares on "
            "the same data) are the baselines; they do not depend on the library. *Persistence* "
            "holds the state (at the window start; at the first sample for the full run): a model "
            "must do much better than it to be of use. The *noise floor* is the true model started "
            "from the noisy measurements and scored against them, about the best any model can do "
            "(– when the test data carry no measurement noise: the floor is then 0). The "
            "*pooled* columns normalise by the range of the whole test set instead, which is wider "
            "when the runs sit at different levels (SOC of the driver run and of the cycle), so "
            "their errors look smaller.",
        )
    )
    for lib, s in ident["libraries"].items():
        if s.get("equations"):
            b.append(("p", f"The {lib} surrogate in physical (SI) units:"))
            b.append(("code", "\n".join(s["equations"])))
        for fig in s["figures"]:
            if "pareto" in fig:
                text = (
                    f"{lib} surrogate: threshold sweep — non-zero terms against the validation error of "
                    f"{ident['window_s']:g}-s windows, each point labelled with its threshold(s); the star "
                    "marks the selected one."
                )
            else:
                text = (
                    f"{lib} surrogate on the test set: the inputs, the true model, the surrogate's free run "
                    f"from the first sample and its rollouts re-started every {ident['window_s']:g} s."
                )
            b.append(("figure", fig, text))

    # -- real vehicles
    real = summary.get("real_vehicles")
    b.append(("h2", "Real vehicles: EPA dynamometer tests"))
    if not real:
        b.append(
            (
                "p",
                "Not run (a quick run, or `[study] epa_validation = false`); "
                "`sindyc-ev validate-epa --out DIR` runs it on its own.",
            )
        )
    else:
        b.extend(_real_vehicle_blocks(real))

    # -- fidelity, reproduction
    b.append(("h2", "Fidelity to the thesis"))
    b.append(
        (
            "p",
            "The plant, the surrogates and the controllers follow the thesis's models; where this "
            "package departs from it (the battery power reading, smooth forms of non-smooth terms, "
            "the planner's discretisation) is documented in `docs/seed_fidelity.md` of the "
            "sindyc-ev repository, and `docs/planning.md`, `docs/identification.md` give the "
            "measured choices.",
        )
    )
    b.append(("h2", "Run time and reproduction"))
    stage_rows = [[name, _fmt(sec, "{:.1f}")] for name, sec in timing.items() if name != "total"]
    stage_rows.append(["**total**", _fmt(timing["total"], "{:.1f}")])
    b.append(("table", ["stage", "wall time [s]"], stage_rows, [False, True]))
    if summary.get("jobs", 1) > 1:
        b.append(
            (
                "p",
                f"The stages ran on {summary['jobs']} worker processes (`run --jobs`): each time is the "
                "stage's own, the stages overlapped, and they add up to more than the total.",
            )
        )
    b.append(
        (
            "p",
            "The run folder holds the configuration as used (`config.toml`, every key resolved) "
            "and every artefact: surrogates (`identification/<library>/surrogate.json`), the plan "
            "(`plan/plan.csv`, `plan/metrics.json`), the closed loops (`closed_loop/<road>/"
            "<controller>/closed_loop.csv`, `metrics.json`) and `summary.json`, from which this "
            "report is rendered. Repeat the run with:",
        )
    )
    b.append(("code", f"sindyc-ev run --config {summary['config_file']} --out NEW_FOLDER"))
    b.append(("table", ["package", "version"], [[k, _fmt(v)] for k, v in summary["versions"].items()], [False, False]))
    return b


def _real_vehicle_blocks(real: dict) -> list[tuple]:
    """The EPA section: what was done, the error table, the reading, the figures."""
    par = real["calibrated_parameters"]

    def cells(table):
        out = []
        for proc in ("udds", "highway"):
            s = table[proc]
            out.append(
                "–"
                if not s["n"]
                else f"{s['median_abs_error_pct']:.1f} / {s['p90_abs_error_pct']:.1f} ({s['median_error_pct']:+.1f})"
            )
        return out

    rows = [
        ["thesis powertrain (η = 0.75, lossless), held-out makes"] + cells(real["thesis_powertrain"]),
        ["calibrated fleet powertrain, calibration makes"] + cells(real["calibration"]),
        ["calibrated fleet powertrain, **held-out makes**"] + cells(real["heldout"]),
    ]
    if "leave_one_make_out" in real:
        rows.append(["fleet powertrain, leave one make out"] + cells(real["leave_one_make_out"]))
    if "per_vehicle" in real:
        rows.append(["vehicle's own calibration, from its other procedure"] + cells(real["per_vehicle"]))
    from sindyc_ev.ev.epa.calibration import parameter_text

    est = parameter_text(par, 3)
    met = real.get("targets_met", {})
    t = real["targets"]["heldout"]
    h, th = real["heldout"], real["thesis_powertrain"]
    return [
        (
            "p",
            f"The general model, given each tested car's equivalent test weight and coast-down road load "
            f"(F = A + B·v + C·v²), drives the UDDS and Highway cycles exactly; its battery energy, over a "
            f"charger efficiency of {par['fixed']['charger_efficiency']:g}, is compared with the wall energy "
            f"EPA measured ({real['n_tests']} tests of the 2022 test-car list). The drive-train loss model "
            f"(copper loss ∝ F²/m, a loss ∝ m·v, auxiliary power, regenerative share) is calibrated by least "
            f"squares on the makes {', '.join(real['calibration_makes'])} and scored on "
            f"{', '.join(real['heldout_makes'])}: {est}.",
        ),
        ("table", ["model", "UDDS: median / p90 abs. error % (median signed)", "Highway"], rows, [False, True, True]),
        (
            "p",
            f"The thesis's powertrain under-predicts the real cars by {-th['udds']['median_error_pct']:.0f} % "
            f"(UDDS) and {-th['highway']['median_error_pct']:.0f} % (Highway): it has no drive-train losses "
            f"and counts no charger. Calibrated, the held-out makes are predicted with a median error of "
            f"{h['udds']['median_abs_error_pct']:.1f} % (UDDS) and {h['highway']['median_abs_error_pct']:.1f} % "
            f"(Highway); the targets (median ≤ {t['median_abs_error_pct']:g} %, p90 ≤ {t['p90_abs_error_pct']:g} %) "
            + ", ".join(f"{k}: {'met' if v else '**not met**'}" for k, v in met.items())
            + ". What a fleet-wide powertrain cannot know is each manufacturer's drive-train efficiency; a "
            "vehicle's own calibration (one parameter, fitted on its other test) recovers most of it. "
            "See `docs/real_vehicles.md`.",
        ),
        ("figure", real["figures"][0], "Predicted against measured energy per km, every EPA test."),
        ("figure", real["figures"][1], "Prediction errors, calibration and held-out makes."),
    ]


def render_markdown(blocks, summary: dict | None = None) -> str:
    """Markdown of ``blocks``; figures link the PNG files (relative paths)."""
    out = []
    road_tables = iter(summary["roads"]) if summary else iter(())
    for block in blocks:
        kind = block[0]
        if kind == "h1":
            out.append(f"# {block[1]}\n")
        elif kind == "h2":
            out.append(f"## {block[1]}\n")
        elif kind == "p":
            out.append(f"{block[1]}\n")
        elif kind == "code":
            out.append(f"```\n{block[1]}\n```\n")
        elif kind == "figure":
            out.append(f"![{block[2]}]({block[1]})\n")
        elif kind == "table":
            headers, rows = block[1], block[2]
            if headers == [h for _, h, _ in TABLE_COLUMNS] and summary:
                out.append(comparison_markdown(next(road_tables)["rows"]))
                continue
            out.append("| " + " | ".join(headers) + " |")
            out.append("|" + "|".join("---:" if n else "---" for n in block[3]) + "|")
            out.extend("| " + " | ".join(r) + " |" for r in rows)
            out.append("")
    return "\n".join(out)


_CSS = """
body { font-family: -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; color: #222;
       max-width: 1080px; margin: 2em auto; padding: 0 1.5em; line-height: 1.45; }
h1 { font-size: 1.7em; border-bottom: 2px solid #2b6cb0; padding-bottom: .3em; }
h2 { font-size: 1.3em; margin-top: 2em; color: #1a365d; border-bottom: 1px solid #ddd; padding-bottom: .2em; }
table { border-collapse: collapse; margin: 1em 0; font-size: .92em; }
th, td { border: 1px solid #d0d7de; padding: .35em .7em; }
th { background: #f0f4f8; text-align: left; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr:nth-child(even) td { background: #fafbfc; }
figure { margin: 1.2em 0; }
figure img { max-width: 100%; border: 1px solid #e2e8f0; }
figcaption { font-size: .9em; color: #555; margin-top: .3em; }
code, pre { font-family: "SFMono-Regular", Consolas, monospace; background: #f6f8fa; }
pre { padding: .8em 1em; border-radius: 4px; overflow-x: auto; }
"""


def _inline(text: str) -> str:
    """HTML of a paragraph with Markdown's **bold**, *italic* and `code`."""
    import re

    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", t)
    t = re.sub(r"\*(.+?)\*", r"<em>\1</em>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


def render_html(blocks, folder: str | Path) -> str:
    """A self-contained HTML page of ``blocks``; figures from ``folder`` embedded as base64 PNG."""
    folder = Path(folder)
    title = next((blk[1] for blk in blocks if blk[0] == "h1"), "sindyc-ev study")
    body = []
    for block in blocks:
        kind = block[0]
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{_inline(block[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{_inline(block[1])}</p>")
        elif kind == "code":
            body.append(f"<pre><code>{html.escape(block[1])}</code></pre>")
        elif kind == "figure":
            data = base64.b64encode((folder / block[1]).read_bytes()).decode("ascii")
            body.append(
                f'<figure><img alt="{html.escape(block[2])}" src="data:image/png;base64,{data}">'
                f"<figcaption>{_inline(block[2])}</figcaption></figure>"
            )
        elif kind == "table":
            headers, rows, numeric = block[1], block[2], block[3]
            head = "".join(f"<th>{_inline(h)}</th>" for h in headers)
            lines = ["<table>", f"<thead><tr>{head}</tr></thead>", "<tbody>"]
            for r in rows:
                cells = "".join(
                    f'<td class="num">{_inline(c)}</td>' if n else f"<td>{_inline(c)}</td>" for c, n in zip(r, numeric)
                )
                lines.append(f"<tr>{cells}</tr>")
            lines.append("</tbody></table>")
            body.append("\n".join(lines))
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def write_report(folder: str | Path) -> tuple[Path, Path]:
    """Render ``folder/summary.json`` into ``folder/report.md`` and ``folder/report.html``."""
    from sindyc_ev.io import atomic_write_text

    folder = Path(folder)
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    blocks = build_blocks(summary)
    md = atomic_write_text(folder / "report.md", render_markdown(blocks, summary))
    page = atomic_write_text(folder / "report.html", render_html(blocks, folder))
    return md, page
