"""What the temperature model owes to each of issue 12's two changes (item 3), measured side by side.

Run::

    .venv/bin/python benchmarks/bench_thermal_ablation.py [--results PATH]

Thermal model, ``library="physics"``, ``derivative="weak"`` (the noise benchmark's best method), trained
on ``generate_dataset(seed=0)`` (8 runs of 2,500 s) with the cooling excitation ``"prbs"`` (before) or
``"mixed"`` (after: off, saturated, thermostat and PRBS segments), with and without the convection
features h(v) = (v² + w²)^(0.89/2), h(v)·T (:func:`sindyc_ev.ev.models.convection_features`),
without noise and with the realistic noise (v 0.05 m/s, SOC 0.01 %, T 0.02 °C). Scored like
``bench_identification_noise.py`` on its hidden runs (US06, HWFET, WLTC 3b with other driver gains,
a thermostat, a warm battery at 32 °C): the mean per-run NRMSE of T over 20-s windows and the full run.
Prints the table and writes ``benchmarks/results/thermal_ablation.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_identification_noise import REALISTIC_NOISE, _git_commit, _versions, hidden_runs, score  # noqa: E402

from sindyc_ev.ev.models import (
    EV_FIT_HINTS,  # noqa: E402
    make_model,  # noqa: E402
)
from sindyc_ev.identification import SINDyCEstimator, generate_dataset  # noqa: E402
from sindyc_ev.io import write_json  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "thermal_ablation.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    model = make_model("thermal")
    without = replace(model.fit_hints, product_features=EV_FIT_HINTS.product_features)
    hidden = hidden_runs(model)
    rows = []
    print(
        f"{'noise':10s}{'cooling':8s}{'convection':12s}{'T win %':>9s}{'T full %':>10s}{'SOC full %':>11s}{'fit s':>7s}"
    )
    for noise_name, noise in (("none", None), ("realistic", REALISTIC_NOISE)):
        for cooling in ("prbs", "mixed"):
            ds = generate_dataset(model, seed=0, n_train=8, duration_s=2500.0, noise_std=noise, cooling=cooling)
            for conv in (False, True):
                model.fit_hints = model.fit_hints if conv else without
                try:
                    t0 = time.perf_counter()
                    est = SINDyCEstimator(library="physics", derivative="weak", weak_window_s=10.0).fit(
                        ds.trajectories("train"), validation=ds.trajectories("validation"), system=model
                    )
                    fit_s = time.perf_counter() - t0
                finally:
                    model.fit_hints = make_model("thermal").fit_hints
                sc = score(est.surrogate_, hidden)
                rows.append(
                    {
                        "noise": noise_name,
                        "cooling": cooling,
                        "convection_features": conv,
                        "t_window_nrmse": sc["window"]["temp_c"],
                        "t_full_nrmse": sc["full"]["temp_c"],
                        "soc_full_nrmse": sc["full"]["soc_pct"],
                        "threshold": est.threshold_,
                        "fit_time_s": fit_s,
                    }
                )
                print(
                    f"{noise_name:10s}{cooling:8s}{str(conv):12s}{100 * sc['window']['temp_c']:9.3f}"
                    f"{100 * sc['full']['temp_c']:10.3f}{100 * sc['full']['soc_pct']:11.3f}{fit_s:7.2f}",
                    flush=True,
                )
    write_json(
        args.results,
        {
            "rows": rows,
            "metric": "mean over the hidden runs of the per-run NRMSE, fraction",
            "packages": _versions(),
            "git_commit": _git_commit(),
        },
    )
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
