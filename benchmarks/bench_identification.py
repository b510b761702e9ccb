"""Benchmark of SINDyC identification (issue #3): accuracy table and fit time.

Run::

    .venv/bin/python benchmarks/bench_identification.py [--quick] [--repeats 5] [--results PATH]

Prints the table and writes ``benchmarks/results/identification.json`` (``--results PATH``:
elsewhere; ``--quick``, the small datasets of a smoke run, writes only to a given ``--results``).
For each registered vehicle model (``SYSTEMS.names("vehicle")``: general, thermal,
thermal-rbatt) a dataset of about 20,000 training samples (8 runs of 2,500 s at dt = 1 s;
am-prbs alternating with the driver on random targets) is simulated; surrogates of every
registered library (``LIBRARIES``: linear, poly2, poly3 and physics, the degree-2 polynomial
plus electrical-power products, see ``sindyc_ev.ev.models.PHYSICS_FEATURES``)
(continuous, plus discrete for the general model) are fitted with the default
sweep of 10 thresholds and compared with the Jacobian linearisation and DMDc
on the test set (a driver run on random targets and the FTP-75 run).
``linear_soc_study`` (general model): training-distribution statistics and the SOC
window errors of linear variants and baselines, with a diagnostic HWFET run (not
part of the test set), to document why the linear SOC model does not beat the
Jacobian on the pooled test set (docs/identification.md).
Fit time = library + sweep of 10 thresholds (each validated by 20-s window
rollouts) + selection, median of ``--repeats`` repeats on 20,000 samples.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.identification import SINDyCEstimator, generate_dataset
from sindyc_ev.identification.baselines import DMDcBaseline, JacobianBaseline, cruise_operating_point
from sindyc_ev.identification.libraries import LIBRARIES
from sindyc_ev.identification.metrics import evaluate
from sindyc_ev.identification.pipeline import identify
from sindyc_ev.io import write_json
from sindyc_ev.signals import excite
from sindyc_ev.system import Exclusion
from sindyc_ev.systems import SYSTEMS

OUT = Path(__file__).resolve().parent / "results" / "identification.json"
TARGETS = {
    "poly_window_v_soc": 0.01,
    "poly_ftp_full": 0.02,
    "fit_time_s": 5.0,
}


def _row(report, pred, group="pooled", role="test"):
    res = report["metrics"][pred][role]
    g = res["pooled"] if group == "pooled" else res["trajectories"][group]
    return {
        s: {
            "one_step": g["one_step"][s]["nrmse"],
            "window": g["window"][s]["nrmse"],
            "window_rel_persistence": g["window"][s]["rel_persistence"],
            "full": g["full"][s]["nrmse"],
        }
        for s in g["window"]
    }


def linear_soc_study(ds) -> dict:
    """Why the linear SOC model does not beat the Jacobian on the pooled test set.

    Training-distribution statistics per trajectory, and the SOC window NRMSE of
    linear variants (none chosen on the test set), plus a diagnostic HWFET run
    (not in the test set) to show the ordering on a gentle cycle.
    """
    model = ds.system
    x_op, u_op = cruise_operating_point(model)

    def stats(trs):
        x = np.concatenate([t.states[:-1] for t in trs])
        u = np.concatenate([t.inputs[:-1] for t in trs])
        return {
            "mean_v_mps": float(x[:, 1].mean()),
            "mean_f_acc_n": float(u[:, 0].mean()),
            "mean_p_acc_kw": float(np.mean(u[:, 0] * x[:, 1]) / 1e3),
            "std_f_acc_n": float(u[:, 0].std()),
            "frac_below_2mps": float(np.mean(x[:, 1] < 2.0)),
        }

    def cycle_run(name, seed):
        return excite(
            model, "cycle", duration_s=0.0, dt_s=ds.dt_s, seed=seed, amplitude=0.5, cycle=load_cycle(name), dither=0.03
        )

    extra = {"hwfet": cycle_run("hwfet", 301), "wltc3b": cycle_run("wltc3b", 300), "us06": cycle_run("us06", 302)}
    out = {"stats": {"train": stats(ds.trajectories("train"))}}
    for name, tr in ds.validation + ds.test + [(f"diag_{k}", v) for k, v in extra.items()]:
        out["stats"][name] = stats([tr])

    def soc(pred):
        res = {}
        for role, items in (
            ("validation", ds.validation),
            ("test", ds.test),
            ("diag_hwfet", [("hwfet", extra["hwfet"])]),
        ):
            r = evaluate(pred, items, window_s=20.0, full=False)
            res[role] = r["pooled"]["window"]["soc_pct"]["nrmse"]
            for k, g in r["trajectories"].items():
                if role != "diag_hwfet":
                    res[k] = g["window"]["soc_pct"]["nrmse"]
        return res

    train, val = ds.trajectories("train"), ds.trajectories("validation")
    driving = [t for n, t in ds.train if "driving" in n]
    signal = [t for n, t in ds.train if "driving" not in n]
    standstill = model.fit_hints.exclusion  # the EV's: v < 2 m/s out of the speed equation
    variants = {
        "sindyc (default)": (train, {}),
        "sindyc, standstill out of every equation": (
            train,
            {"exclusion": Exclusion(standstill.state, standstill.below)},
        ),
        "sindyc, no standstill exclusion": (train, {"exclusion": None}),
        "sindyc, discrete": (train, {"kind": "discrete"}),
        "sindyc, driver runs only": (driving, {}),
        "sindyc, signal runs only": (signal, {}),
        "sindyc, + WLTC 3b run": (train + [extra["wltc3b"]], {}),
        "sindyc, + WLTC 3b + US06 runs": (train + [extra["wltc3b"], extra["us06"]], {}),
    }
    out["soc_window_nrmse"] = {
        "jacobian": soc(JacobianBaseline(model, x_op, u_op, dt_s=ds.dt_s)),
        "dmdc": soc(DMDcBaseline(dt_s=ds.dt_s).fit(train, model)),
    }
    for name, (trs, kw) in variants.items():
        est = SINDyCEstimator(library="linear", dt_s=ds.dt_s, **kw).fit(trs, validation=val, system=model)
        out["soc_window_nrmse"][name] = soc(est.surrogate_)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small datasets (smoke run)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="where to save the JSON results (default: benchmarks/results/identification.json; "
        "with --quick: not saved unless given)",
    )
    args = ap.parse_args(argv)
    n_train, duration = (2, 600.0) if args.quick else (8, 2500.0)
    libs = LIBRARIES.names()
    results = {
        "config": {
            "n_train": n_train,
            "duration_s": duration,
            "dt_s": 1.0,
            "signal": "am-prbs + driving",
            "seed": 0,
            "window_s": 20.0,
            "machine": platform.platform(),
            "cpus": os.cpu_count(),
        },
        "nrmse_definition": "RMSE / (max - min of the true state over the group), fraction",
        "runs": [],
        "targets": TARGETS,
    }
    print(
        f"{'model':14s}{'library':8s}{'kind':11s}{'pred':9s}{'state':8s}"
        f"{'win%':>9s}{'win/pers':>9s}{'ftp full%':>10s}{'test full%':>11s}"
    )
    datasets = {}
    for model in SYSTEMS.names("vehicle"):
        t0 = time.perf_counter()
        ds = generate_dataset(model, n_train=n_train, duration_s=duration, seed=0)
        datasets[model] = ds
        gen_s = time.perf_counter() - t0
        combos = [(lib, "continuous") for lib in libs]
        if model == "general":
            combos += [(lib, "discrete") for lib in libs]
        for lib, kind in combos:
            est, rep = identify(ds, library=lib, kind=kind)
            entry = {
                "model": model,
                "library": lib,
                "kind": kind,
                "n_samples": est.n_samples_,
                "dataset_time_s": gen_s,
                "fit_time_s": est.fit_time_s_,
                "threshold": est.threshold_,
                "nonzero_terms": rep["fit"]["nonzero_terms"],
                "sweep": rep["sweep"],
                "test": {},
                "test_ftp75": {},
                "validation": {},
            }
            for pred in ("sindyc", "jacobian", "dmdc"):
                entry["test"][pred] = _row(rep, pred)
                entry["test_ftp75"][pred] = _row(rep, pred, "test_ftp75")
                entry["validation"][pred] = _row(rep, pred, role="validation")
            results["runs"].append(entry)
            for pred in ("sindyc", "jacobian", "dmdc"):
                if pred != "sindyc" and (lib != "linear"):
                    continue
                for s, r in entry["test"][pred].items():
                    if s == "v_mps" and lib != "linear":
                        continue
                    ftp = entry["test_ftp75"][pred][s]["full"]
                    print(
                        f"{model:14s}{lib:8s}{kind:11s}{pred:9s}{s:8s}{100 * r['window']:9.4f}"
                        f"{r['window_rel_persistence']:9.3f}{100 * ftp:10.3f}{100 * r['full']:11.3f}"
                    )
    study = linear_soc_study(datasets["general"])
    results["linear_soc_study"] = study
    print("linear SOC, 20-s window NRMSE % (validation | test pooled | driver | FTP-75 | HWFET diag)")
    for name, r in study["soc_window_nrmse"].items():
        print(
            f"  {name:42s} {100 * r['validation']:6.3f} | {100 * r['test']:6.3f} | "
            f"{100 * r['test_driving']:6.3f} | {100 * r['test_ftp75']:6.3f} | "
            f"{100 * r['diag_hwfet']:6.3f}"
        )
    # fit time on ~20,000 samples
    ds = datasets["general"]
    timing = {}
    for lib in libs:
        times = []
        for _ in range(args.repeats):
            est = SINDyCEstimator(library=lib, dt_s=ds.dt_s).fit(
                ds.trajectories("train"), validation=ds.trajectories("validation"), system=ds.system
            )
            times.append(est.fit_time_s_)
        timing[lib] = {
            "median_s": float(np.median(times)),
            "all_s": times,
            "n_samples": est.n_samples_,
            "n_thresholds": len(est.sweep_),
        }
        print(
            f"fit time general/{lib}: median {np.median(times):.2f} s over {args.repeats} repeats "
            f"({est.n_samples_} samples, {len(est.sweep_)} thresholds)"
        )
    results["fit_time"] = timing
    # verdicts
    verdict = {}
    for r in results["runs"]:
        if r["model"] != "general" and r["kind"] == "continuous":
            t, f = r["test"]["sindyc"]["temp_c"], r["test_ftp75"]["sindyc"]["temp_c"]
            verdict[f"{r['model']}/{r['library']}/temp_c"] = {
                "window_nrmse": t["window"],
                "window_rel_persistence": t["window_rel_persistence"],
                "ftp_full_nrmse": f["full"],
                "better_than_persistence": t["window_rel_persistence"] < 1.0,
            }
        if r["model"] == "general" and r["library"] != "linear":
            key = f"general/{r['library']}/{r['kind']}"
            t, f = r["test"]["sindyc"], r["test_ftp75"]["sindyc"]
            verdict[key] = {
                "window_v_below_1pct": t["v_mps"]["window"] < 0.01,
                "window_soc_below_1pct": t["soc_pct"]["window"] < 0.01,
                "ftp_full_v_below_2pct": f["v_mps"]["full"] < 0.02,
                "ftp_full_soc_below_2pct": f["soc_pct"]["full"] < 0.02,
            }
        if r["library"] == "linear":
            key = f"{r['model']}/linear/{r['kind']}"
            verdict[key] = {
                s: {b: r["test"]["sindyc"][s]["window"] < r["test"][b][s]["window"] for b in ("jacobian", "dmdc")}
                for s in r["test"]["sindyc"]
            }
    verdict["fit_time_below_5s"] = {k: v["median_s"] < 5.0 for k, v in timing.items()}
    results["verdict"] = verdict
    path = args.results or (None if args.quick else OUT)
    if path is not None:
        write_json(path, results)
        print(f"wrote {path}")
    for k, v in verdict.items():
        print(k, v)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
