"""Real measured benchmarks of nonlinear system identification: Cascaded Tanks and EMPS.

Protocol (the ``nonlinear_benchmarks`` splits, :mod:`sindyc_ev.data`): every choice — the library
and the sparsity threshold — is made on the free run of a validation block carved from the end
of the training record (the last 20 %); the chosen configuration is then refitted on the whole
training record, and the test record is used once, for the reported number: the RMSE of the free
run over ``y[n_init:]`` (Cascaded Tanks: n_init 5, in V; EMPS: n_init 20, in mm), the latent
states started from the first ``n_init`` test samples only.

The fit is :class:`sindyc_ev.identification.simulation_error.SimulationErrorSINDyC` (the model
of ``identify --fit simulation``); the systems are data-only (``System(..., rhs=None)``):
Cascaded Tanks with the upper level ``h1_v`` latent and the lower level kept within the sensor's
0–10 V (the tank overflows at the top: ``enforced_bounds``); EMPS with the velocity ``v_mps`` latent and
the known kinematics ``dq/dt = v``. EMPS is read from ``--emps DIR`` (DATA_EMPS.mat and
DATA_EMPS_PULSES.mat: not shipped, see :data:`sindyc_ev.data.EMPS_SOURCE`); ``--emps-decimate K``
fits and simulates it at K ms (inputs averaged over each step, a deviation from the 1-kHz
protocol, written into the results).

Usage::

    python benchmarks/bench_real.py [--libraries linear,poly2] [--emps DIR [--emps-decimate 10]]

Writes ``benchmarks/results/real.json`` and prints a table beside the published numbers.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sindyc_ev import System
from sindyc_ev.data import benchmark_rmse, cascaded_tanks, emps
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.identification.evaluation import free_run
from sindyc_ev.identification.simulation_error import SimulationErrorSINDyC, identify_simulation
from sindyc_ev.simulation import Trajectory
from sindyc_ev.system import FitHints, ProductFeature

RESULTS = Path(__file__).resolve().parent / "results" / "real.json"

#: Published test RMSE on the same protocol (issue 23; units of each benchmark's score).
PUBLISHED = {
    "cascaded_tanks": {
        "grey-box, physical overflow model": 0.18,
        "CT-SUBNET (Beintema et al. 2023), median": 0.30,
        "neural state space (Forgione & Piga 2021)": 0.33,
        "NLSS2 (Relan et al. 2017)": 0.34,
        "GP-prior state space": 0.45,
        "linear output-error (peer)": 0.590,
        "plain pysindy, three delays (peer)": 0.577,
        "best linear approximation": 0.75,
        "sindyc-ev before issue 23 (README commands)": 2.645,
    },
    "emps": {
        "CT-SUBNET (Beintema et al. 2023)": 4.61,
        "Janot's physical model, open loop": 8.84,
        "sindyc-ev before issue 23 (physics library, hand-differentiated)": 15.3,
        "N4SID": 21.1,
    },
}
TARGETS = {"cascaded_tanks": 0.30, "emps": 8.8}


#: Torricelli's outflow ~ sqrt(level), for library ``linear+features`` (smoothed below 0.1 V).
TANK_FEATURES = tuple(
    ProductFeature(f"sqrt({h})", (), uncentred=(h,), smooth=((h, 0.5, 0.1),)) for h in ("h1_v", "h2_v")
)
#: Coulomb friction ~ sign(v), smoothed below 1 mm/s: v (v² + w²)^(-1/2).
EMPS_FEATURES = (ProductFeature("sign(v_mps)", (("v_mps", 1),), uncentred=("v_mps",), smooth=(("v_mps", -1.0, 1e-3),)),)


def _tanks_system():
    return System(
        "cascaded_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        input_bounds={"u_v": (0.0, 10.0)},
        enforced_bounds={"h2_v": (0.0, 10.0)},
        fit_hints=FitHints(product_features=TANK_FEATURES),
        description="Cascaded Tanks: upper level h1 latent, lower level h2 measured (sensor volts)",
    )


def _emps_system():
    return System(
        "emps",
        states=[("qm_m", "m"), ("v_mps", "m/s")],
        inputs=[("vir_v", "V")],
        rhs=None,
        kinematics={"qm_m": "v_mps"},
        fit_hints=FitHints(product_features=EMPS_FEATURES),
        description="EMPS: position measured, velocity latent (dq/dt = v known)",
    )


def _trajectory(system, record, latent_index, decimate=1):
    t, u, y = record.time_s, record.u, record.y[:, 0]
    if decimate > 1:
        n = (t.size // decimate) * decimate
        t = t[:n:decimate]
        u = u[:n].reshape(-1, decimate, u.shape[1]).mean(axis=1)
        y = y[:n:decimate]
    x = np.full((t.size, 2), np.nan)
    x[:, 1 - latent_index] = y
    return Trajectory.of(system, t - t[0], x, u)


def _dataset(system, train: Trajectory, val_share: float = 0.2) -> IdentificationDataset:
    n = train.time_s.size
    cut = n - int(np.ceil(val_share * n))
    block = (  # noqa: E731
        lambda a, b: train.replace(
            time_s=train.time_s[a:b],
            states=train.states[a:b],
            inputs=train.inputs[a:b],
        )
    )
    dt = float(train.time_s[1] - train.time_s[0])
    return IdentificationDataset(
        system.name, None, dt, [("train", block(0, cut))], [("train_validation", block(cut, n))], [], {}, system
    )


def run_benchmark(name, system, train, test, bench, libraries, n_init, score_rows):
    """Choose the library and threshold on the validation block, refit on the whole record, test once."""
    ds = _dataset(system, train)
    candidates = {}
    t0 = time.perf_counter()
    for lib in libraries:
        tl = time.perf_counter()
        try:
            est, rep = identify_simulation(ds, library=lib, n_init=n_init)
        except Exception as exc:  # noqa: BLE001 - a failing candidate is recorded, not hidden
            candidates[lib] = {"failed": f"{type(exc).__name__}: {exc}"}
            continue
        score = min(
            (
                p["validation_free_run_nrmse_pct"]
                for p in rep["sweep"]
                if p["validation_free_run_nrmse_pct"] is not None and np.isfinite(p["validation_free_run_nrmse_pct"])
            ),
            default=float("inf"),
        )
        candidates[lib] = {
            "est": est,
            "validation_nrmse_pct": score,
            "threshold": rep["threshold"],
            "sweep": rep["sweep"],
            "time_s": time.perf_counter() - tl,
        }
    ok = {k: v for k, v in candidates.items() if "est" in v and np.isfinite(v["validation_nrmse_pct"])}
    if not ok:
        return {"failed": "every candidate diverged on validation", "candidates": _public(candidates)}
    lib = min(ok, key=lambda k: ok[k]["validation_nrmse_pct"])
    chosen = ok[lib]["est"]
    final = SimulationErrorSINDyC(**chosen.get_params()).fit([train], system=system, init=chosen)
    x_hat = free_run(final.surrogate_, test, n_init=n_init)
    k = list(system.state_names).index(final.output_names_[0])
    y = test.states[:, k]
    rmse = benchmark_rmse(bench, y[:, None], x_hat[:, k][:, None])
    total = time.perf_counter() - t0
    return {
        "chosen": {"library": lib, "threshold": final.threshold, "terms": int(np.count_nonzero(final.coef_))},
        "test_rmse": rmse,
        "unit": bench.score_unit,
        "target": TARGETS[name],
        "meets_target": bool(rmse <= TARGETS[name]),
        "diverged": bool(not np.isfinite(rmse)),
        "equations": final.surrogate_.equations(),
        "conditioning": final.conditioning_,
        "ipopt_status": final.solver_status_,
        "time_s": total,
        "candidates": _public(candidates),
        "published": PUBLISHED[name],
        "n_init": n_init,
    }


def _public(candidates):
    return {k: {kk: vv for kk, vv in v.items() if kk != "est"} for k, v in candidates.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--libraries",
        default="linear,poly2,linear+features",
        help="candidate libraries of the Cascaded Tanks (default %(default)s)",
    )
    p.add_argument("--emps-libraries", default="linear,linear+features,poly2")
    p.add_argument("--emps", type=Path, default=None, metavar="DIR")
    p.add_argument("--emps-decimate", type=int, default=10)
    p.add_argument("--skip-tanks", action="store_true")
    p.add_argument("--results", type=Path, default=RESULTS, help="the JSON file to update (default %(default)s)")
    args = p.parse_args(argv)
    libs = [s.strip() for s in args.libraries.split(",") if s.strip()]
    results = json.loads(args.results.read_text()) if args.results.is_file() else {}
    results["protocol"] = __doc__.split("\n\n")[1]
    if not args.skip_tanks:
        b = cascaded_tanks()
        tanks = _tanks_system()
        results["cascaded_tanks"] = run_benchmark(
            "cascaded_tanks",
            tanks,
            _trajectory(tanks, b.train, 0),
            _trajectory(tanks, b.test, 0),
            b,
            libs,
            b.n_init,
            None,
        )
    if args.emps is not None:
        b = emps(args.emps)
        sysm = _emps_system()
        d = max(1, int(args.emps_decimate))
        bd = replace(b, n_init=max(1, b.n_init // d))
        emps_libs = [s.strip() for s in args.emps_libraries.split(",") if s.strip()]
        res = run_benchmark(
            "emps",
            sysm,
            _trajectory(sysm, b.train, 1, d),
            _trajectory(sysm, b.test, 1, d),
            bd,
            emps_libs,
            bd.n_init,
            None,
        )
        res["decimate"] = d
        res["note"] = (
            f"fitted and scored at {d} ms (inputs averaged per step, every {d}-th position), "
            "n_init scaled to the same 20 ms"
            if d > 1
            else "the 1-kHz protocol"
        )
        results["emps"] = res
    elif "emps" not in results:
        results["emps"] = {"skipped": "no --emps DIR given; the files are not shipped", "published": PUBLISHED["emps"]}
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(results, indent=2, default=float) + "\n")
    for name in ("cascaded_tanks", "emps"):
        r = results.get(name, {})
        if "test_rmse" in r:
            flag = "meets" if r["meets_target"] else "MISSES"
            print(
                f"{name}: test RMSE {r['test_rmse']:.3f} {r['unit']} ({r['chosen']}) — {flag} the target "
                f"{r['target']} {r['unit']}; {r['time_s']:.0f} s"
            )
        else:
            print(f"{name}: {r.get('failed') or r.get('skipped')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
