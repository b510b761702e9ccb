"""``sindyc-ev validate-epa``: the vehicle model against the EPA's dynamometer tests of real electric cars."""

from __future__ import annotations

import argparse
import time

from sindyc_ev.cli._common import add_output, print_line

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "validate-epa",
        help="hold the vehicle model against EPA dynamometer tests of real EVs",
        description="Predict the energy consumption of the EPA's 2022 certification tests of "
        "electric vehicles (UDDS and Highway, charge depleting) from each car's test "
        "weight and road-load coefficients, calibrate the powertrain (drive-train "
        "losses, regenerative share) on part of the manufacturers by least squares "
        "and score it on the others. Writes validation.csv, summary.json, "
        "calibration.json, report.md, parity.png and error_histogram.png into --out.",
    )
    p.add_argument(
        "--holdout",
        default=None,
        metavar="MAKE[,MAKE...]",
        help="manufacturers kept out of the calibration (case-insensitive; default: every fourth "
        "make in alphabetical order, starting with the third)",
    )
    p.add_argument(
        "--no-cross-validation",
        action="store_true",
        help="skip the leave-one-make-out scores (about half the run time)",
    )
    p.add_argument(
        "--no-per-vehicle",
        action="store_true",
        help="skip each vehicle's own calibration (one procedure predicting the other)",
    )
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.ev.epa.calibration import summary_markdown, targets_met, validate_epa, validation_csv
    from sindyc_ev.ev.plots.epa import plot_error_histogram, plot_parity
    from sindyc_ev.io import atomic_write_text, check_output, run_folder, write_json

    t0 = time.perf_counter()
    check_output(args.out, args.force)
    holdout = None if args.holdout is None else [h for h in args.holdout.split(",") if h.strip()]
    res = validate_epa(
        holdout,
        per_vehicle=not args.no_per_vehicle,
        cross_validate=not args.no_cross_validation,
        progress=lambda msg: print_line(f"validate-epa: {msg} ({time.perf_counter() - t0:.0f} s)"),
    )
    summary = dict(res.summary, targets_met=targets_met(res.summary))
    with run_folder(args.out, force=args.force) as tmp:
        atomic_write_text(tmp / "validation.csv", validation_csv(res.rows))
        write_json(tmp / "summary.json", summary)
        write_json(tmp / "calibration.json", res.fit.to_dict())
        atomic_write_text(tmp / "report.md", "# Real vehicles: EPA dynamometer tests\n\n" + summary_markdown(summary))
        plot_parity(res.rows, tmp / "parity.png")
        plot_error_histogram(res.rows, tmp / "error_histogram.png")
    for key in ("thesis_powertrain", "calibration", "heldout", "leave_one_make_out", "per_vehicle"):
        if key in summary:
            s = summary[key]
            print_line(
                f"{key:>18}: "
                + "; ".join(
                    f"{proc} median |error| {s[proc]['median_abs_error_pct']:.1f} %, p90 {s[proc]['p90_abs_error_pct']:.1f} % "
                    f"(median {s[proc]['median_error_pct']:+.1f} %, n = {s[proc]['n']})"
                    for proc in ("udds", "highway")
                )
            )
    met = summary["targets_met"]
    print_line(
        "held-out targets (median <= 5 %, p90 <= 10 %): "
        + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in met.items())
    )
    print_line(
        f"wrote {args.out}/validation.csv, summary.json, calibration.json, report.md, parity.png, "
        f"error_histogram.png in {time.perf_counter() - t0:.1f} s"
    )
    return 0
