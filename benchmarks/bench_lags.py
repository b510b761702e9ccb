"""Cascaded Tanks in delay coordinates with known shifts (``identify --lags``), on the benchmark protocol.

Protocol (as :mod:`bench_real`): train on Est, test on Val, n_init 5, RMSE over ``y[5:]`` in V.
Every choice — the lags ``NA`` (outputs) and ``NB`` (inputs), the library and the sparsity
threshold — is made on the free run of the validation block, the last 20 % of Est: for each
candidate the threshold is chosen by the estimator on that block (``selection="full"``, as
``identify --csv``), and the candidates are compared by the block's free-run RMSE from its first
5 samples. The chosen configuration is refitted at its threshold on the whole Est record
(``identify --refit-all``) and the test record is used once, for the reported number.

The model: :class:`sindyc_ev.identification.SINDyCEstimator` with ``kind="discrete"`` on the
delay coordinates of :mod:`sindyc_ev.identification.lags` (``h2_v[k+1] = f(h2_v[k..k-NA+1],
u_v[k..k-NB+1])``; the lag states shifted exactly); the lower level kept within the sensor's
0–10 V (``enforced_bounds``, as in bench_real). Compared with plain pysindy on three delays
(0.577 V, issue 23) and the published figures.

Usage::

    python benchmarks/bench_lags.py [--na 1,2,3,4,5] [--nb 1,2,3,4,5] [--libraries linear,poly2,poly3]

Updates the ``lags`` key of ``benchmarks/results/real.json`` and prints the table; exits 1 when the
protocol's model diverges or is no better than the test record's mean held constant (a failure).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
import warnings
from pathlib import Path

import numpy as np

from sindyc_ev import System
from sindyc_ev.data import benchmark_rmse, cascaded_tanks
from sindyc_ev.errors import SindycEvError
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.identification.estimator import SINDyCEstimator
from sindyc_ev.identification.lags import lag_info, lagged_dataset, lagged_free_run, shift_map
from sindyc_ev.simulation import Trajectory

RESULTS = Path(__file__).resolve().parent / "results" / "real.json"
PLAIN_PYSINDY_THREE_DELAYS_V = 0.577
TARGET_V = 0.30


def tanks_system():
    return System(
        "cascaded_tanks",
        states=[("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        input_bounds={"u_v": (0.0, 10.0)},
        enforced_bounds={"h2_v": (0.0, 10.0)},
        description="Cascaded Tanks: lower level h2 measured (sensor volts)",
    )


def _trajectory(system, record):
    return Trajectory.of(system, record.time_s - record.time_s[0], record.y[:, :1], record.u)


def _block(tr, a, b):
    return tr.replace(time_s=tr.time_s[a:b], states=tr.states[a:b], inputs=tr.inputs[a:b])


def fit(system, lags, library, train, validation, dt, thresholds=None):
    """The lagged estimator on ``train``, threshold chosen on ``validation`` (raw records)."""
    ds = IdentificationDataset(system.name, None, dt, [("train", train)], [("validation", validation)], [], {}, system)
    lds = lagged_dataset(ds, lags)
    kw = {} if thresholds is None else {"thresholds": thresholds}
    est = SINDyCEstimator(
        library=library,
        kind="discrete",
        dt_s=dt,
        window_s=20 * dt,
        selection="full",
        shifts=shift_map(system, lags),
        **kw,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est.fit(lds.trajectories("train"), validation=lds.trajectories("validation"), system=lds.system)
    est.surrogate_.info["lags"] = lag_info(system, lags)
    return est


def free_run_rmse(sur, traj, bench, n_init):
    x_hat = lagged_free_run(sur, traj, n_init=n_init)
    return benchmark_rmse(bench, traj.states[:, :1], x_hat[:, :1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--na", default="1,2,3,4,5")
    p.add_argument("--nb", default="1,2,3,4,5")
    p.add_argument("--libraries", default="linear,poly2,poly3")
    p.add_argument("--results", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    nas = [int(s) for s in args.na.split(",")]
    nbs = [int(s) for s in args.nb.split(",")]
    libs = [s.strip() for s in args.libraries.split(",") if s.strip()]
    b = cascaded_tanks()
    system = tanks_system()
    train_all, test = _trajectory(system, b.train), _trajectory(system, b.test)
    n = train_all.time_s.size
    cut = n - int(np.ceil(0.2 * n))
    train, val = _block(train_all, 0, cut), _block(train_all, cut, n)
    t0 = time.perf_counter()
    candidates = []
    for na, nb, lib in itertools.product(nas, nbs, libs):
        if max(na, nb) < 2 or max(na, nb) > b.n_init:
            continue  # no delay coordinates / a window longer than the protocol's initialisation window
        lags = {"h2_v": na, "u_v": nb}
        tc = time.perf_counter()
        row = {"na": na, "nb": nb, "library": lib}
        try:
            est = fit(system, lags, lib, train, val, b.dt_s)
        except SindycEvError as exc:
            row["failed"] = f"{type(exc).__name__}: {exc}"
            candidates.append(row)
            continue
        rmse = free_run_rmse(est.surrogate_, val, b, b.n_init)
        row.update(
            threshold=est.threshold_,
            terms=int(np.count_nonzero(est.coef_)),
            validation_rmse_v=rmse if np.isfinite(rmse) else None,
            time_s=time.perf_counter() - tc,
        )
        candidates.append(row)
        print(f"NA={na} NB={nb} {lib:7s} thr={est.threshold_:<7g} validation RMSE {rmse:.4f} V", flush=True)
    ok = [c for c in candidates if c.get("validation_rmse_v") is not None]
    if not ok:
        raise SystemExit("every candidate failed or diverged on the validation block")
    y_test = test.states[b.n_init :, 0]
    constant_v = float(np.sqrt(np.mean((y_test - y_test.mean()) ** 2)))
    best = min(ok, key=lambda c: c["validation_rmse_v"])
    out = {
        "protocol": __doc__.split("\n\n")[1],
        **_final(system, best, train_all, test, b, constant_v),
        "plain_pysindy_three_delays_v": PLAIN_PYSINDY_THREE_DELAYS_V,
        "test_constant_rmse_v": constant_v,
        "n_init": b.n_init,
        "candidates": candidates,
    }
    # Rules fixed AFTER the primary test figure above was first seen (it is worse than a constant): shown for
    # what they say, not as the protocol's result. The peer's structure (three delays of y and u, the library
    # chosen on validation), and parsimony (the fewest terms within 10 % of the best validation RMSE).
    peer = [c for c in ok if c["na"] == 3 and c["nb"] == 3]
    near = [c for c in ok if c["validation_rmse_v"] <= 1.1 * best["validation_rmse_v"]]
    post = {"note": "rules fixed after the primary test figure was seen; not the protocol's result"}
    if peer:
        post["three_delays_library_on_validation"] = _final(
            system, min(peer, key=lambda c: c["validation_rmse_v"]), train_all, test, b, constant_v
        )
    post["fewest_terms_within_10pct_of_best_validation"] = _final(
        system, min(near, key=lambda c: (c["terms"], c["validation_rmse_v"])), train_all, test, b, constant_v
    )
    out["post_hoc"] = post
    out["time_s"] = time.perf_counter() - t0
    results = json.loads(args.results.read_text()) if args.results.is_file() else {}
    results["lags"] = out
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(results, indent=2, default=float) + "\n")
    print(
        f"cascaded_tanks, delay coordinates (a constant scores {constant_v:.3f} V; plain pysindy, three delays, "
        f"{PLAIN_PYSINDY_THREE_DELAYS_V} V; target {TARGET_V} V); {out['time_s']:.0f} s"
    )
    for label, r in [("protocol", out)] + [(k, v) for k, v in post.items() if k != "note"]:
        c = r["chosen"]
        flag = "WORSE THAN A CONSTANT" if r["worse_than_constant"] else ("meets" if r["meets_target"] else "misses")
        print(
            f"  {label}: --lags h2_v={c['lags']['h2_v']},u_v={c['lags']['u_v']} {c['library']} (threshold "
            f"{c['threshold']:g}, {c['terms']} terms): validation {c['validation_rmse_v']:.3f} V, TEST RMSE "
            f"{r['test_rmse']:.3f} V ({flag})"
        )
    return 1 if out["worse_than_constant"] or out["diverged"] else 0


def _final(system, cand, train_all, test, bench, constant_v):
    """Refit ``cand`` at its threshold on the whole training record; its test figures."""
    lags = {"h2_v": cand["na"], "u_v": cand["nb"]}
    final = fit(system, lags, cand["library"], train_all, train_all, bench.dt_s, thresholds=(cand["threshold"],))
    rmse = free_run_rmse(final.surrogate_, test, bench, bench.n_init)
    return {
        "chosen": {
            "lags": lags,
            "library": cand["library"],
            "threshold": cand["threshold"],
            "terms": int(np.count_nonzero(final.coef_)),
            "validation_rmse_v": cand["validation_rmse_v"],
        },
        "test_rmse": rmse,
        "unit": "V",
        "diverged": bool(not np.isfinite(rmse)),
        "worse_than_constant": bool(not rmse < constant_v),
        "target": TARGET_V,
        "meets_target": bool(rmse <= TARGET_V),
        "ratio_to_plain_pysindy": rmse / PLAIN_PYSINDY_THREE_DELAYS_V,
        "equations": final.surrogate_.equations(),
    }


if __name__ == "__main__":
    raise SystemExit(main())
