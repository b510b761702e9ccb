"""Real measured benchmarks of nonlinear system identification: Cascaded Tanks and EMPS.

Protocol (the ``nonlinear_benchmarks`` splits, :mod:`sindyc_ev.data`): every choice — the library,
the sparsity threshold and, with ``--starts``, the start — is made on the free run of a validation block carved from the end
of the training record (the last 20 %), simulated from the record's first ``n_init`` samples through to the
block's end and scored on the block; the chosen configuration is then refitted on the whole
training record, and the test record is used once, for the reported number: the RMSE of the free
run over ``y[n_init:]`` (Cascaded Tanks: n_init 5, in V; EMPS: n_init 20, in mm), the latent
states started from the first ``n_init`` test samples only.

The fit is :class:`sindyc_ev.identification.simulation_error.SimulationErrorSINDyC` (the model
of ``identify --fit simulation``); the systems are the data-only ones shipped in
:mod:`sindyc_ev.data.systems` (the file a user passes to ``identify --system``): Cascaded Tanks with
the upper level ``h1_v`` latent and both levels kept within 0–10 V (the tanks overflow at the top:
``enforced_bounds``; a candidate without the latent level's bound is scored too); EMPS with the
velocity ``v_mps`` latent and the known kinematics ``dq/dt = v``. EMPS is read from ``--emps DIR``
(DATA_EMPS.mat and DATA_EMPS_PULSES.mat: not shipped, see :data:`sindyc_ev.data.EMPS_SOURCE`) and
scored on the 1-kHz protocol; its NLP is fitted on every k-th sample
(:func:`~sindyc_ev.identification.simulation_error.auto_fit_every`), its model simulated at 1 kHz.
Wall and CPU seconds are recorded (the machine may be shared: CPU seconds are the steadier figure).

Usage::

    python benchmarks/bench_real.py [--libraries linear,linear+features,poly2] [--emps DIR] [--starts K]

Writes ``benchmarks/results/real.json`` and prints a table beside the published numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from sindyc_ev import System
from sindyc_ev.data import benchmark_rmse, cascaded_tanks, emps
from sindyc_ev.data import systems as data_systems
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.identification.evaluation import free_run
from sindyc_ev.identification.simulation_error import identify_simulation
from sindyc_ev.simulation import Trajectory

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


def tanks_variant(enforced_bounds: dict, fit_hints, description: str) -> System:
    """The shipped tanks system's signals with other bounds on the levels and other fit hints."""
    return System(
        data_systems.tanks.name,
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        input_bounds={"u_v": (0.0, 10.0)},
        enforced_bounds=enforced_bounds,
        fit_hints=fit_hints,
        description=description,
    )


#: The physical structures the validation block compares (each equation's terms; ``1``: the sensor's offset):
#: Torricelli's outflows, and each tank's outflow with a linear term too (a two-term orifice law, a·√h + b·h).
_T = {k: tuple(v) for k, v in data_systems.TANK_SUPPORT_TORRICELLI.items()}
TANK_STRUCTURES = {
    "Torricelli outflows": _T,
    "Torricelli + linear lower-tank outflow": {"h1_v": _T["h1_v"], "h2_v": _T["h2_v"] + ("h2_v",)},
    "Torricelli + linear upper-tank outflow": {"h1_v": _T["h1_v"] + ("h1_v",), "h2_v": _T["h2_v"] + ("h1_v",)},
}


def _tanks_structure(support: dict, signed: bool = True) -> System:
    """The shipped tanks system (both levels within 0–10 V, its features, its signs) restricted to ``support``;
    ``signed=False``: the flows' coefficients free of their physical signs."""
    t = data_systems.tanks
    hints = dataclasses.replace(t.fit_hints, support=support, signs=t.fit_hints.signs if signed else {})
    return tanks_variant(dict(t.enforced_bounds), hints, t.description + ("" if signed else " (unsigned)"))


def _tanks_system(h1_bounded: bool = True, physical_support: bool = True):
    """The shipped tanks system (:mod:`sindyc_ev.data.systems`: the physical structure with the upper
    tank's overflow); ``h1_bounded=False`` drops the latent level's 0–10 V bound, ``physical_support=False``
    lets the sparse fit use every term of the library (candidates the validation block scores too)."""
    t = data_systems.tanks
    if h1_bounded and physical_support:
        return t
    bounds = dict(t.enforced_bounds)
    if not h1_bounded:
        bounds.pop("h1_v")
    hints = t.fit_hints if physical_support else dataclasses.replace(t.fit_hints, support={})
    return tanks_variant(
        bounds,
        hints,
        t.description + ("" if h1_bounded else " (h1 unbounded)") + ("" if physical_support else " (every term)"),
    )


#: The physical signs of the axis's coefficients (the drive pushes; viscous, Coulomb and Stribeck friction brake;
#: the direction-dependent viscous term is free), a candidate the validation block scores beside the shipped,
#: unsigned system.
EMPS_SIGNS = {"v_mps": {"vir_v": 1, "v_mps": -1, "sign(v_mps)": -1, "stribeck(v_mps)": -1}}
#: The axis's candidate structures (the validation block chooses): Janot et al. 2019's model, and with the
#: direction-dependent viscous friction |v| and the Stribeck term added one after the other.
EMPS_STRUCTURES = {
    "Janot's model": data_systems.EMPS_SUPPORT_JANOT,
    "Janot's model + |v|": {"v_mps": (*data_systems.EMPS_SUPPORT_JANOT["v_mps"], "abs(v_mps)")},
    "Janot's model + |v| + Stribeck": data_systems.EMPS_SUPPORT,
}


def _emps_system(support: dict | None = None, signed: bool = False, features: tuple | None = None) -> System:
    """The shipped EMPS system restricted to ``support`` (None: the shipped one; ``{}``: every term of the
    library); ``signed``: with :data:`EMPS_SIGNS`; ``features``: in place of the shipped ones."""
    e = data_systems.emps
    if support is None and not signed and features is None:
        return e
    hints = dataclasses.replace(
        e.fit_hints,
        support=e.fit_hints.support if support is None else support,
        product_features=e.fit_hints.product_features if features is None else features,
    )
    if signed:
        hints = dataclasses.replace(hints, signs=EMPS_SIGNS)
    return System(
        e.name,
        states=[("qm_m", "m"), ("v_mps", "m/s")],
        inputs=[("vir_v", "V")],
        rhs=None,
        kinematics=dict(e.kinematics),
        fit_hints=hints,
        description=e.description + ("" if support != {} else " (every term)") + (" (signed)" if signed else ""),
    )


def _trajectory(system, record, latent_index, decimate=1):
    """A benchmark record as ``system``'s trajectory, the unmeasured state NaN (latent)."""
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


def validation_candidate(
    label: str, system, record, latent_index: int, n_init: int, rmse_key: str = "val_rmse", **fit_kw
) -> dict:
    """One candidate of a validation-only grid (``tanks_overflow_grid.py``, ``emps_friction_grid.py``): ``system``
    swept over thresholds on ``record`` with its last 20 % held out; the validation block's free-run NRMSE, the
    sweep, the validation RMSE per output (``rmse_key``, e.g. ``"val_rmse_v"`` in volts) and the equations, or the
    failure (recorded, not hidden). The test record is not read."""
    t0, c0 = time.perf_counter(), time.process_time()
    out: dict = {"label": label}
    try:
        ds = _dataset(system, _trajectory(system, record, latent_index))
        est, rep = identify_simulation(ds, library="linear+features", n_init=n_init, **fit_kw)
        chosen = next(p for p in rep["sweep"] if p["threshold"] == rep["threshold"])
        out.update(
            threshold=rep["threshold"],
            sweep=rep["sweep"],
            validation_nrmse_pct=chosen["validation_free_run_nrmse_pct"],
            **{rmse_key: {k: v.get("rmse") for k, v in rep["validation_free_run"].items()}},
            equations=est.surrogate_.equations(),
        )
    except Exception as exc:  # noqa: BLE001 - a failing candidate is recorded, not hidden
        out["failed"] = f"{type(exc).__name__}: {exc}"
    out.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0)
    return out


def write_validation_grid(path: Path, labels, run, protocol: str | None = None) -> dict:
    """Run ``run(label)`` (:func:`validation_candidate`) for each label, adding each result to the grid JSON at
    ``path`` (kept from earlier runs), with the best candidate on validation; returns the grid."""
    results = json.loads(path.read_text()) if path.is_file() else {"candidates": {}}
    if protocol:
        results["protocol"] = protocol
    for label in labels:
        r = run(label)
        results["candidates"][label] = r
        print(
            f"{label}: validation free-run NRMSE {r.get('validation_nrmse_pct', float('nan')):.4f} %"
            f" ({r['wall_s']:.0f} s) {r.get('failed', '')}",
            flush=True,
        )
    ok = {k: v for k, v in results["candidates"].items() if "validation_nrmse_pct" in v}
    results["best_on_validation"] = min(ok, key=lambda k: ok[k]["validation_nrmse_pct"]) if ok else None
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, default=float) + "\n")
    return results


def run_benchmark(name, candidates_spec, train_of, test_of, bench, n_init, starts: int = 1):
    """Choose the candidate (system variant, library) and threshold on the validation block, refit the
    chosen one on the whole training record, score the test record once.

    ``candidates_spec``: ``[(label, system, library), ...]``; ``train_of(system)`` / ``test_of(system)``
    give the records as that system's trajectories. The fit's grid follows
    :func:`~sindyc_ev.identification.simulation_error.auto_fit_every` (every sample of the tanks; every
    k-th of EMPS's 1-kHz record), the simulation and the score are at the records' own step.
    """
    candidates = {}
    t0, c0 = time.perf_counter(), time.process_time()
    for label, system, lib in candidates_spec:
        tl, cl = time.perf_counter(), time.process_time()
        ds = _dataset(system, train_of(system))
        try:
            est, rep = identify_simulation(ds, library=lib, n_init=n_init, starts=starts)
        except Exception as exc:  # noqa: BLE001 - a failing candidate is recorded, not hidden
            candidates[label] = {"failed": f"{type(exc).__name__}: {exc}"}
            continue
        chosen_point = next(p for p in rep["sweep"] if p["threshold"] == rep["threshold"])
        candidates[label] = {
            "est": est,
            "system": system,
            "library": lib,
            "validation_nrmse_pct": chosen_point["validation_free_run_nrmse_pct"],
            "threshold": rep["threshold"],
            "fit_every": rep["fit_every"],
            "sweep": rep["sweep"],
            "starts": rep.get("starts"),
            "time_s": time.perf_counter() - tl,
            "cpu_s": time.process_time() - cl,
        }
    ok = {k: v for k, v in candidates.items() if "est" in v and np.isfinite(v["validation_nrmse_pct"])}
    if not ok:
        return {"failed": "every candidate diverged on validation", "candidates": _public(candidates)}
    label = min(ok, key=lambda k: ok[k]["validation_nrmse_pct"])
    chosen, system = ok[label]["est"], ok[label]["system"]
    train, test = train_of(system), test_of(system)
    final = chosen.refit([train], system=system)
    x_hat = free_run(final.surrogate_, test, n_init=n_init)
    k = list(system.state_names).index(final.output_names_[0])
    y = test.states[:, k]
    rmse = benchmark_rmse(bench, y[:, None], x_hat[:, k][:, None])
    return {
        "chosen": {
            "candidate": label,
            "library": ok[label]["library"],
            "threshold": final.threshold,
            "support": getattr(final, "support_", None) or "every term of the library",
            "terms": int(np.count_nonzero(final.coef_)),
            "fit_every": int(final.fit_every),
        },
        "test_rmse": rmse,
        "unit": bench.score_unit,
        "target": TARGETS[name],
        "meets_target": bool(rmse <= TARGETS[name]),
        "diverged": bool(not np.isfinite(rmse)),
        "equations": final.surrogate_.equations(),
        "conditioning": final.conditioning_,
        "ipopt_status": final.solver_status_,
        "time_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "candidates": _public(candidates),
        "published": PUBLISHED[name],
        "n_init": n_init,
        "dt_s": float(test.time_s[1] - test.time_s[0]),
        "starts": starts,
    }


def _public(candidates):
    return {k: {kk: vv for kk, vv in v.items() if kk not in ("est", "system")} for k, v in candidates.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--libraries",
        default="linear,linear+features",
        help="candidate libraries of the Cascaded Tanks, each with the shipped system's features (both "
        "levels within 0-10 V) and every term; linear+features also without the latent level's bound, and "
        "restricted to the shipped physical support (default %(default)s)",
    )
    p.add_argument("--emps-libraries", default="linear,linear+features")
    p.add_argument("--emps", type=Path, default=None, metavar="DIR")
    p.add_argument("--skip-tanks", action="store_true")
    p.add_argument(
        "--starts",
        type=int,
        default=1,
        help="starts of each candidate's sweep (identify --starts; the best on validation is kept)",
    )
    p.add_argument("--results", type=Path, default=RESULTS, help="the JSON file to update (default %(default)s)")
    args = p.parse_args(argv)
    libs = [s.strip() for s in args.libraries.split(",") if s.strip()]
    results = json.loads(args.results.read_text()) if args.results.is_file() else {}
    results["protocol"] = __doc__.split("\n\n")[1]
    if not args.skip_tanks:
        b = cascaded_tanks()
        spec = [(f"{lib}, h1 in 0-10 V, every term", _tanks_system(True, False), lib) for lib in libs]
        if "linear+features" in libs:
            spec.append(("linear+features, h1 unbounded, every term", _tanks_system(False, False), "linear+features"))
            shipped = {k: tuple(v) for k, v in data_systems.TANK_SUPPORT.items()}
            for name, support in TANK_STRUCTURES.items():
                label = f"linear+features, h1 in 0-10 V, {name}" + (" (shipped)" if support == shipped else "")
                spec.append((label, _tanks_structure(support), "linear+features"))
                if support == shipped:
                    label = f"linear+features, h1 in 0-10 V, {name}, unsigned"
                    spec.append((label, _tanks_structure(support, signed=False), "linear+features"))
        results["cascaded_tanks"] = run_benchmark(
            "cascaded_tanks",
            spec,
            lambda s: _trajectory(s, b.train, 0),
            lambda s: _trajectory(s, b.test, 0),
            b,
            b.n_init,
            args.starts,
        )
    if args.emps is not None:
        b = emps(args.emps)
        emps_libs = [s.strip() for s in args.emps_libraries.split(",") if s.strip()]
        spec = [(f"{lib}, every term", _emps_system({}), lib) for lib in emps_libs]
        if "linear+features" in emps_libs:
            shipped = {k: tuple(v) for k, v in data_systems.EMPS_SUPPORT.items()}
            for name, support in EMPS_STRUCTURES.items():
                label = f"linear+features, {name}" + (" (shipped)" if support == shipped else "")
                spec.append((label, _emps_system(support), "linear+features"))
            label = "linear+features, " + next(reversed(EMPS_STRUCTURES)) + ", signed"
            spec.append((label, _emps_system(None, True), "linear+features"))
        res = run_benchmark(
            "emps",
            spec,
            lambda s: _trajectory(s, b.train, 1),
            lambda s: _trajectory(s, b.test, 1),
            b,
            b.n_init,
            args.starts,
        )
        res["note"] = (
            f"the 1-kHz protocol: simulated and scored at 1 kHz over y[{b.n_init}:] in mm, the latent velocity "
            f"started from the first {b.n_init} test samples; the NLP fitted on every "
            f"{res.get('chosen', {}).get('fit_every', '?')}-th sample (inputs averaged over each coarse step)"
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
                f"{r['target']} {r['unit']}; {r['time_s']:.0f} s wall, {r.get('cpu_s', float('nan')):.0f} s CPU"
            )
        else:
            print(f"{name}: {r.get('failed') or r.get('skipped')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
