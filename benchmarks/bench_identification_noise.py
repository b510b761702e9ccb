"""Benchmark of SINDyC identification under measurement noise (issue #12, item 6).

Run::

    .venv/bin/python benchmarks/bench_identification_noise.py [--quick] [--models general,thermal]
        [--libraries linear,poly2,physics] [--results PATH] [--derivative-default]

Prints the table and writes ``benchmarks/results/identification_noise.json`` (``--results PATH``:
elsewhere; ``--quick``, the small datasets of a smoke run, writes only to a given ``--results``).

For each model (default: the general EV model; ``--models general,thermal`` adds the thermal
one, whose ``temp_c`` is then a target too) and each noise level on the training and validation
states — none, realistic (``REALISTIC_NOISE``: v 0.05 m/s, SOC 0.01 %, T 0.02 °C, restricted to
the model's states) and 3× realistic — one dataset is simulated
(``generate_dataset(model, seed=0, noise_std=...)``: 8 runs of 2,500 s, or 2 × 600 s with
``--quick``) and reused by every library and method:

* ``SINDyCEstimator(derivative=...)`` with ``"midpoint"`` (the estimator's default), ``"weak"``
  (``weak_window_s=10``), ``"auto"`` (fits both, keeps the better on validation), ``"data"``
  (the default of ``identify``: a noise estimate of the training states picks midpoint or weak,
  :func:`~sindyc_ev.identification.noise.choose_derivative`) and ``"smoothed"``; and
  ``selection="window+full"`` for midpoint and weak;
* an MLP: the project's :class:`~sindyc_ev.identification.baselines.MLPBaseline` (one-step
  increments, discrete) and :class:`MidpointMLP` here (``MLPRegressor``, 10 tanh neurons, lbfgs,
  standardised inputs, on ``(x_mid, u) -> (x[k+1] - x[k]) / dt`` of the learned states, rolled
  out as a continuous model with ``ds/dt = v``), fitted on the same noisy training runs;
* the :class:`~sindyc_ev.identification.metrics.Persistence` reference.

Every predictor is scored on **hidden** noise-free runs that are not in the dataset: the
speed-following driver with gains other than the defaults (τ = 1.5 s, K_i = 50 N/(m/s·s)) on
US06, HWFET and WLTC 3b (``HIDDEN_RUNS``), starting at rest with SOC 60 % and a warm battery (T 32 °C, so that the thermostat works), with the
dataset's cycle dither (0.03), cooled by a thermostat alone (``cooling="thermostat"``; the
training data have the default ``"mixed"`` cooling: off, saturated, thermostat and PRBS segments). Metric: the ``"mean"`` group of
:func:`~sindyc_ev.identification.metrics.evaluate` (the mean over the three runs of the
per-run NRMSE, each run normalised by its own range), of 20-s windows and of the full run.

Targets (``TARGETS``, issue #12): (a) with realistic noise, the best method's full-run SOC
NRMSE within 1.5× of its noise-free value, and its v window NRMSE ≤ 0.05 %; (b) the selected
surrogate never worse than persistence on any state (window and full run; a boolean per row);
(c) fit time of ``auto`` ≤ 2× that of ``midpoint``; (d) thermal model: the best temperature
model's 20-s window NRMSE ≤ the better MLP's and its full-run NRMSE ≤ 1 %. Fit times are one fit
each (wall clock). (e) issue 23: the full-run SOC NRMSE with noise over its noise-free value, side
by side for ``midpoint``, ``auto`` and the default ``data`` (targets: ``auto`` within 1.36×, the
old default ``midpoint`` 2.22×; the default follows the data, so it should match ``auto`` when
noisy and ``midpoint`` when clean), and what ``data`` chose at each level.

``--derivative-default`` runs only what (e) needs (methods midpoint, auto, data; no MLP) and
stores it under the key ``derivative_default`` of the results file, leaving the other runs there
as they are.

pykoopman is left out: ``pip install --dry-run pykoopman`` (1.2.1) pins numpy 1.26.0, scipy
1.11.2, scikit-learn 1.1.3 and torch 2.1, which conflict with the project's scipy ≥ 1.13 and
pysindy 2 (scikit-learn ≥ 1.5).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import sindyc_ev
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.excitation import SpeedFollowingDriver
from sindyc_ev.ev.models import make_model
from sindyc_ev.identification import SINDyCEstimator, generate_dataset
from sindyc_ev.identification.baselines import MLPBaseline, fit_standardised_mlp
from sindyc_ev.identification.metrics import Persistence, evaluate
from sindyc_ev.io import write_json
from sindyc_ev.signals import excite

OUT = Path(__file__).resolve().parent / "results" / "identification_noise.json"
REALISTIC_NOISE = {"v_mps": 0.05, "soc_pct": 0.01, "temp_c": 0.02}
NOISE_LEVELS = {"none": 0.0, "realistic": 1.0, "3x": 3.0}
#: (name, cycle, driver time constant s, integral gain N/(m/s s), seed): hidden test runs.
HIDDEN_RUNS = [
    ("hidden_us06", "us06", 2.5, 30.0, 501),
    ("hidden_hwfet", "hwfet", 1.0, 80.0, 502),
    ("hidden_wltc3b", "wltc3b", 2.0, 20.0, 503),
]
HIDDEN_SOC0_PCT, HIDDEN_T0_C = 60.0, 32.0
METHODS = {
    "midpoint": {"derivative": "midpoint"},
    "weak": {"derivative": "weak", "weak_window_s": 10.0},
    "auto": {"derivative": "auto", "weak_window_s": 10.0},
    "data": {"derivative": "data", "weak_window_s": 10.0},
    "smoothed": {"derivative": "smoothed"},
    "midpoint+wf": {"derivative": "midpoint", "selection": "window+full"},
    "weak+wf": {"derivative": "weak", "weak_window_s": 10.0, "selection": "window+full"},
}
TARGETS = {
    "soc_full_noise_ratio_max": 1.5,
    "v_window_nrmse_max": 0.0005,
    "never_worse_than_persistence": True,
    "auto_vs_midpoint_fit_time_ratio_max": 2.0,
    "temp_window_le_mlp": True,
    "temp_full_nrmse_max": 0.01,
    "soc_full_noise_ratio_auto_max": 1.36,
    "soc_full_noise_ratio_midpoint_issue23": 2.22,
}
#: The methods of (e), ``--derivative-default``.
DEFAULT_METHODS = ("midpoint", "auto", "data")


class MidpointMLP:
    """MLP on midpoint rates: ``(x_mid, u) -> (x[k+1] - x[k]) / dt`` of the learned states.

    A continuous predictor for :func:`evaluate` (``rhs`` on the full state; kinematic states
    get their known rate, e.g. ``ds/dt = v``); rollouts take the same RK4 sub-steps and
    ``v ≥ 0`` projection as the surrogates.
    """

    kind = "continuous"

    def __init__(
        self,
        hidden: int = 10,
        dt_s: float = 1.0,
        alpha: float = 1e-4,
        max_iter: int = 2000,
        seed: int = 0,
        substeps: int = 2,
    ):
        self.hidden, self.dt_s, self.alpha = int(hidden), float(dt_s), float(alpha)
        self.max_iter, self.seed, self.substeps = int(max_iter), int(seed), int(substeps)

    def fit(self, trajectories, system):
        names = tuple(system.state_names)
        kin = dict(system.kinematics)
        self.state_names = self.states = names
        self.learned_state_names = tuple(n for n in names if n not in kin)
        self._il = [names.index(n) for n in self.learned_state_names]
        self._kin = [(names.index(s), names.index(r)) for s, r in kin.items()]
        self.enforced_bounds = {"v_mps": (0.0, np.inf)} if "v_mps" in names else {}
        zs, ys = [], []
        for tr in trajectories:
            x = tr.states[:, [tr.state_names.index(n) for n in names]][:, self._il]
            zs.append(np.hstack([0.5 * (x[:-1] + x[1:]), tr.inputs[:-1]]))
            ys.append((x[1:] - x[:-1]) / self.dt_s)
        fit_standardised_mlp(self, np.concatenate(zs), np.concatenate(ys))
        return self

    def rhs(self, x, u):
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = np.broadcast_to(x, shape + x.shape[-1:])
        u = np.broadcast_to(u, shape + u.shape[-1:])
        z = (np.concatenate([x[..., self._il], u], axis=-1) - self.z_mean_) / self.z_std_
        rate = (np.tanh(z @ self.w1_ + self.b1_) @ self.w2_ + self.b2_) * self.y_std_
        out = np.zeros(shape + x.shape[-1:])
        out[..., self._il] = rate
        for i, r in self._kin:
            out[..., i] = x[..., r]
        return out


def hidden_runs(model) -> list:
    """The noise-free hidden test runs (other cycles, driver gains and initial SOC than the data)."""
    x0 = model.default_x0()
    x0[list(model.state_names).index("soc_pct")] = HIDDEN_SOC0_PCT
    if "temp_c" in model.state_names:
        x0[list(model.state_names).index("temp_c")] = HIDDEN_T0_C
    out = []
    for name, cyc, tau, ki, seed in HIDDEN_RUNS:
        tr = excite(
            model,
            "cycle",
            duration_s=0.0,
            dt_s=1.0,
            seed=seed,
            x0=x0.copy(),
            cycle=load_cycle(cyc),
            dither=0.03,
            cooling="thermostat",
            driver=SpeedFollowingDriver(time_constant_s=tau, integral_gain_npms=ki),
        )
        out.append((name, tr))
    return out


def score(pred, runs) -> dict:
    """Mean per-run NRMSE (20-s windows, full run) per learned state, and per run."""
    r = evaluate(pred, runs, window_s=20.0, full=True)
    m = r["mean"]
    return {
        "window": {s: m["window"][s]["nrmse"] for s in m["window"]},
        "window_rel_persistence": {s: m["window"][s]["rel_persistence"] for s in m["window"]},
        "full": {s: m["full"][s]["nrmse"] for s in m["full"]},
        "per_run": {
            k: {
                "window": {s: g["window"][s]["nrmse"] for s in g["window"]},
                "full": {s: g["full"][s]["nrmse"] for s in g["full"]},
            }
            for k, g in r["trajectories"].items()
        },
    }


def _git_commit() -> str | None:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                timeout=10,
                cwd=Path(__file__).resolve().parent,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        return None


def _versions() -> dict:
    import pysindy
    import scipy
    import sklearn

    return {
        "sindyc_ev": sindyc_ev.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "scikit-learn": sklearn.__version__,
        "pysindy": getattr(pysindy, "__version__", None),
        "python": platform.python_version(),
    }


def _fmt(sc, states):
    return "".join(f"{100 * sc['window'][s]:8.4f}{100 * sc['full'][s]:8.3f}" for s in states)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small datasets (smoke run)")
    ap.add_argument("--models", default="general", help="comma-separated EV models (general, thermal)")
    ap.add_argument(
        "--libraries",
        default="linear,poly2,physics,physics-convection",
        help="comma-separated libraries (physics-convection only on models that offer the features)",
    )
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    ap.add_argument("--mlp-max-iter", type=int, default=1000, help="lbfgs iterations of the MLPs")
    ap.add_argument(
        "--derivative-default",
        action="store_true",
        help="only target (e): methods midpoint, auto, data, no MLP; stored under 'derivative_default' "
        "of the results file, the other runs kept",
    )
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="where to save the JSON results (default: benchmarks/results/identification_noise.json; "
        "with --quick: not saved unless given)",
    )
    args = ap.parse_args(argv)
    n_train, duration = (2, 600.0) if args.quick else (8, 2500.0)
    libs = [s for s in args.libraries.split(",") if s]
    methods = list(DEFAULT_METHODS) if args.derivative_default else [s for s in args.methods.split(",") if s]
    t_start = time.perf_counter()
    path = args.results or (None if args.quick else OUT)
    if args.derivative_default and path is not None:
        section, path = path, None  # written at the end, under one key of the file
    results = {
        "config": {
            "n_train": n_train,
            "duration_s": duration,
            "dt_s": 1.0,
            "seed": 0,
            "window_s": 20.0,
            "quick": bool(args.quick),
            "mlp_max_iter": args.mlp_max_iter,
            "models": args.models.split(","),
            "libraries": libs,
            "methods": {m: METHODS[m] for m in methods},
            "realistic_noise": REALISTIC_NOISE,
            "noise_levels": NOISE_LEVELS,
            "hidden_runs": [
                {
                    "name": n,
                    "cycle": c,
                    "time_constant_s": tau,
                    "integral_gain_npms": ki,
                    "seed": s,
                    "soc0_pct": HIDDEN_SOC0_PCT,
                    "temp0_c": HIDDEN_T0_C,
                    "dither": 0.03,
                }
                for n, c, tau, ki, s in HIDDEN_RUNS
            ],
            "machine": platform.platform(),
            "cpus": os.cpu_count(),
            "packages": _versions(),
            "git_commit": _git_commit(),
            "note": "machine shared with another job during the run; fit times are one fit each",
        },
        "metric": "mean over the hidden runs of the per-run NRMSE (RMSE / range of the true state in "
        "that run), fraction; 20-s windows and the full free run",
        "pykoopman": (
            "left out: pykoopman 1.2.1 pins numpy==1.26.0, scipy 1.11.2, scikit-learn 1.1.3 "
            "and torch 2.1 (pip install --dry-run), which conflict with the project's "
            "scipy and pysindy 2 / scikit-learn"
        ),
        "runs": [],
        "targets": TARGETS,
    }
    mlps = (("mlp-increment", MLPBaseline), ("mlp-midpoint", MidpointMLP))
    for model_name in args.models.split(","):
        model = make_model(model_name)
        learned = [s for s in model.state_names if s not in model.kinematics]
        hidden = hidden_runs(model)
        pers = score(Persistence(model.state_names, learned, 1.0), hidden)
        results["runs"].append(
            {"model": model_name, "noise": "-", "library": "-", "method": "persistence", "scores": pers}
        )
        head = "".join(f"{s[:4] + ' win%':>8s}{'full%':>8s}" for s in learned)
        print(f"\n{model_name}: hidden runs {[n for n, *_ in HIDDEN_RUNS]}, mean per-run NRMSE in %")
        print(f"{'noise':10s}{'library':9s}{'method':13s}{head}{'fit s':>8s}  >=pers  chosen")
        print(f"{'-':10s}{'-':9s}{'persistence':13s}{_fmt(pers, learned)}")
        for level, factor in NOISE_LEVELS.items():
            noise = {k: factor * v for k, v in REALISTIC_NOISE.items() if k in model.state_names} if factor else None
            t0 = time.perf_counter()
            ds = generate_dataset(model, seed=0, n_train=n_train, duration_s=duration, noise_std=noise)
            gen_s = time.perf_counter() - t0
            train, val = ds.trajectories("train"), ds.trajectories("validation")
            rows = []
            for lib in libs:
                if lib == "physics-convection" and "convection" not in model.fit_hints.optional_features:
                    continue  # the general model has no temperature, hence no convection features
                for meth in methods:
                    t0 = time.perf_counter()
                    try:
                        est = SINDyCEstimator(library=lib, dt_s=1.0, **METHODS[meth]).fit(
                            train, validation=val, system=model
                        )
                    except Exception as exc:  # noqa: BLE001 - a benchmark records the failure and goes on
                        print(f"{level:10s}{lib:9s}{meth:13s} FAILED: {type(exc).__name__}: {exc}")
                        rows.append(
                            {
                                "model": model_name,
                                "noise": level,
                                "noise_std": noise,
                                "library": lib,
                                "method": meth,
                                "error": f"{type(exc).__name__}: {exc}",
                            }
                        )
                        continue
                    fit_s = time.perf_counter() - t0
                    print(f"  fitted {level}/{lib}/{meth} in {fit_s:.1f} s", file=sys.stderr, flush=True)
                    rows.append(
                        {
                            "model": model_name,
                            "noise": level,
                            "noise_std": noise,
                            "library": lib,
                            "method": meth,
                            "fit_time_s": fit_s,
                            "estimator_fit_time_s": est.fit_time_s_,
                            "dataset_time_s": gen_s,
                            "n_samples": est.n_samples_,
                            "threshold": est.threshold_,
                            "derivative_chosen": getattr(est, "derivative_", None),
                            "derivative_scores": getattr(est, "derivative_scores_", None),
                            "derivative_choice": _choice(est),
                            "nonzero_terms": int(np.count_nonzero(est.coef_)),
                            "scores": score(est.surrogate_, hidden),
                        }
                    )
            for name, cls in () if args.derivative_default else mlps:
                t0 = time.perf_counter()
                pred = cls(hidden=10, dt_s=1.0, max_iter=args.mlp_max_iter).fit(train, model)
                fit_s = time.perf_counter() - t0
                rows.append(
                    {
                        "model": model_name,
                        "noise": level,
                        "noise_std": noise,
                        "library": "mlp",
                        "method": name,
                        "fit_time_s": fit_s,
                        "scores": score(pred, hidden),
                    }
                )
            for r in rows:
                if "scores" not in r:
                    continue
                sc = r["scores"]
                r["not_worse_than_persistence"] = bool(
                    all(sc[h][s] <= pers[h][s] for h in ("window", "full") for s in learned)
                )
                print(
                    f"{level:10s}{r['library']:9s}{r['method']:13s}{_fmt(sc, learned)}{r['fit_time_s']:8.2f}"
                    f"  {str(r['not_worse_than_persistence']):6s}  {r.get('derivative_chosen') or ''}"
                )
            results["runs"].extend(rows)
            print(f"  [{level}: dataset {gen_s:.1f} s, elapsed {time.perf_counter() - t_start:.0f} s]", flush=True)
            if path is not None:  # partial results, in case the run is stopped
                write_json(path, dict(results, complete=False, elapsed_s=time.perf_counter() - t_start))
    results["verdict"] = verdicts(results)
    results["elapsed_s"] = time.perf_counter() - t_start
    results["complete"] = True
    if args.derivative_default:
        _print_default(results["verdict"])
        if not args.quick or args.results is not None:
            import json

            whole = json.loads(section.read_text()) if section.exists() else {}
            whole["derivative_default"] = results
            write_json(section, whole)
            print(f"wrote {section} (key derivative_default)")
        return 0
    if path is not None:
        write_json(path, results)
        print(f"wrote {path}")
    print("\ntargets:")
    for k, v in results["verdict"].items():
        print(f"  {k}: {v}")
    return 0


def _choice(est) -> dict | None:
    """What ``derivative="data"`` decided, and on which noise estimate (None for other methods)."""
    c = getattr(est, "derivative_choice_", None)
    if c is None:
        return None
    return {"method": c["method"], "reason": c["reason"], "noise": c["noise"]}


def default_ratios(rows) -> dict:
    """(e): per library and noise level, the full-run SOC NRMSE over its noise-free value for midpoint,
    auto and data (the default), and what data chose."""
    key = {(r["noise"], r["library"], r["method"]): r for r in rows}
    out: dict = {}
    for noise, lib, meth in key:
        if noise == "none" or meth not in DEFAULT_METHODS:
            continue
        clean = key.get(("none", lib, meth))
        if clean is None:
            continue
        entry = out.setdefault(lib, {}).setdefault(noise, {"soc_full_ratio": {}})
        entry["soc_full_ratio"][meth] = (
            key[(noise, lib, meth)]["scores"]["full"]["soc_pct"] / clean["scores"]["full"]["soc_pct"]
        )
        if meth == "data":
            entry["data_chose"] = key[(noise, lib, meth)]["derivative_chosen"]
            entry["data_chose_noise_free"] = clean["derivative_chosen"]
    for lib in out.values():
        for entry in lib.values():
            r = entry["soc_full_ratio"]
            if "auto" in r:
                entry["auto_ok"] = r["auto"] <= TARGETS["soc_full_noise_ratio_auto_max"]
            if "data" in r:
                entry["data_ok"] = r["data"] <= TARGETS["soc_full_noise_ratio_auto_max"]
    return out


def _print_default(verdict) -> None:
    print("\n(e) full-run SOC NRMSE, noisy / noise-free (targets: auto <= 1.36x; midpoint 2.22x in issue 23)")
    print(
        f"{'model':9s}{'library':10s}{'noise':11s}{'midpoint':>9s}{'auto':>9s}{'data':>9s}  data chose (none / noisy)"
    )
    for model, v in verdict.items():
        for lib, by_noise in v.get("e_derivative_default", {}).items():
            for noise, e in by_noise.items():
                r = e["soc_full_ratio"]
                cells = "".join(f"{r[m]:9.3f}" if m in r else f"{'-':>9s}" for m in DEFAULT_METHODS)
                chose = f"{e.get('data_chose_noise_free')} / {e.get('data_chose')}"
                print(f"{model:9s}{lib:10s}{noise:11s}{cells}  {chose}")


def verdicts(results) -> dict:
    """The issue's targets, evaluated (see the module docstring)."""
    out = {}
    rows = [r for r in results["runs"] if "scores" in r and r["library"] not in ("-", "mlp")]
    for model in sorted({r["model"] for r in rows}):
        mr = [r for r in rows if r["model"] == model]
        key = {(r["noise"], r["library"], r["method"]): r for r in mr}
        real = [r for r in mr if r["noise"] == "realistic"]
        v = {}
        if real:
            best = min(real, key=lambda r: r["scores"]["full"]["soc_pct"])
            clean = key.get(("none", best["library"], best["method"]))
            ratio = best["scores"]["full"]["soc_pct"] / clean["scores"]["full"]["soc_pct"] if clean else None
            vw = best["scores"]["window"]["v_mps"]
            v["a_best_realistic"] = {
                "library": best["library"],
                "method": best["method"],
                "soc_full_nrmse": best["scores"]["full"]["soc_pct"],
                "soc_full_nrmse_noise_free": clean["scores"]["full"]["soc_pct"] if clean else None,
                "soc_full_ratio": ratio,
                "soc_full_ratio_ok": ratio is not None and ratio <= 1.5,
                "v_window_nrmse": vw,
                "v_window_ok": vw <= TARGETS["v_window_nrmse_max"],
            }
            per = {}
            for r in real:
                c = key.get(("none", r["library"], r["method"]))
                if c:
                    per[f"{r['library']}/{r['method']}"] = (
                        r["scores"]["full"]["soc_pct"] / c["scores"]["full"]["soc_pct"]
                    )
            v["a_soc_full_ratio_realistic_over_none"] = per
            v["a_v_window_ok_realistic"] = {
                f"{r['library']}/{r['method']}": r["scores"]["window"]["v_mps"] <= TARGETS["v_window_nrmse_max"]
                for r in real
            }
        v["e_derivative_default"] = default_ratios(mr)
        v["b_not_worse_than_persistence"] = {
            f"{r['noise']}/{r['library']}/{r['method']}": r["not_worse_than_persistence"] for r in mr
        }
        v["b_all_rows_ok"] = all(v["b_not_worse_than_persistence"].values())
        ratios = {}
        for (noise, lib, meth), r in key.items():
            if meth == "auto" and (noise, lib, "midpoint") in key:
                ratios[f"{noise}/{lib}"] = r["fit_time_s"] / key[(noise, lib, "midpoint")]["fit_time_s"]
        v["c_auto_over_midpoint_fit_time"] = ratios
        v["c_all_ok"] = bool(ratios) and all(
            x <= TARGETS["auto_vs_midpoint_fit_time_ratio_max"] for x in ratios.values()
        )
        allr = [r for r in results["runs"] if r["model"] == model and "scores" in r]
        if any("temp_c" in r["scores"]["window"] for r in allr):
            for level in ("none", "realistic"):
                sindy = [r for r in rows if r["model"] == model and r["noise"] == level]
                mlps = [r for r in allr if r["library"] == "mlp" and r["noise"] == level]
                if not sindy or not mlps:
                    continue
                best = min(sindy, key=lambda r: r["scores"]["window"]["temp_c"])
                best_full = min(sindy, key=lambda r: r["scores"]["full"]["temp_c"])
                mlp_w = min(r["scores"]["window"]["temp_c"] for r in mlps)
                v[f"d_temperature_{level}"] = {
                    "best_window": f"{best['library']}/{best['method']}",
                    "window_nrmse": best["scores"]["window"]["temp_c"],
                    "mlp_window_nrmse": mlp_w,
                    "window_ok": best["scores"]["window"]["temp_c"] <= mlp_w,
                    "best_full": f"{best_full['library']}/{best_full['method']}",
                    "full_nrmse": best_full["scores"]["full"]["temp_c"],
                    "full_ok": best_full["scores"]["full"]["temp_c"] <= TARGETS["temp_full_nrmse_max"],
                }
        out[model] = v
    return out


if __name__ == "__main__":
    raise SystemExit(main())
