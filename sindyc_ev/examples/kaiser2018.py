"""Kaiser, Kutz & Brunton (2018) on Lotka–Volterra: SINDYc vs DMDc vs a neural network.

The comparison of "Sparse identification of nonlinear dynamics for model
predictive control in the low-data limit" (Proc. R. Soc. A 474:20180335), on
the predator–prey system of :mod:`sindyc_ev.systems.lotka_volterra`, set up as
the authors' code does (github.com/eurika-kaiser/SINDY-MPC, ``EX_LOTKA_VOLTERRA``):

* **data**: the true system under the paper's squared-multisine forcing from
  ``x0 = (60, 50)``, sampled at ``dt = 0.1``; a model is trained on the first
  ``n`` samples and judged by a free-run prediction over a later window of the
  same run (t = 300 … 400 in the paper's length sweep);
* **models**: SINDYc (a degree-2 polynomial SINDyC surrogate; the threshold is
  chosen on the training data only, so no model sees more than ``n`` samples),
  DMDc about the known equilibrium (the authors' form, no offset), and a
  one-hidden-layer network of 10 tanh neurons predicting the one-step
  increment (their NARX network with one delay; scikit-learn's
  ``MLPRegressor`` with L-BFGS instead of MATLAB's ``narxnet``);
* **control**: NMPC with each model as prediction model (the true system as
  the plant), the paper's horizon of 10 steps (1 time unit), ``Q = diag(1, 1)``,
  ``R_u = R_Δu = 0.5``, ``−20 ≤ u ≤ 20``, ``predator ≥ 10``, from the state the
  forcing leaves at t = 200, steering to the equilibrium ``(100, 20)``.

Examples
--------
>>> from sindyc_ev.examples.kaiser2018 import truth, fit_models, prediction_error
>>> run = truth(t_end_s=120.0)
>>> models = fit_models(run, 200, names=("sindyc", "dmdc"))
>>> err = {k: prediction_error(m, run, t0_s=100.0) for k, m in models.items()}
>>> bool(err["sindyc"] < 0.01 < err["dmdc"])
True
"""

from __future__ import annotations

import math
import time

import numpy as np

from sindyc_ev.systems import lotka_volterra as lvmod

__all__ = [
    "truth",
    "head",
    "fit_models",
    "prediction_error",
    "data_length_table",
    "mpc_run",
    "mpc_table",
    "MODELS",
    "settling_time_s",
]

#: The compared models, in table order.
MODELS = ("sindyc", "dmdc", "mlp")


def truth(t_end_s: float = 400.0, *, noise: float = 0.0, seed: int = 0):
    """The true system under the paper's forcing, ``t = 0 … t_end_s`` at ``dt = 0.1`` (RK4, 10 sub-steps).

    ``noise``: Gaussian measurement noise as a share of each state's standard deviation
    (the paper's length sweep uses 0.05); the returned trajectory carries it.
    """
    from sindyc_ev.simulation import simulate

    lv = lvmod.lotka_volterra()
    t = np.arange(0.0, t_end_s + 0.5 * lvmod.DT_S, lvmod.DT_S)
    traj = simulate(lv, t, np.array(lvmod.X0), inputs=lvmod.kaiser_forcing(t)[:-1, None], substeps=10)
    if noise > 0:
        rng = np.random.default_rng(seed)
        x = traj.states + noise * traj.states.std(axis=0) * rng.standard_normal(traj.states.shape)
        traj = traj.replace(states=x, metadata=dict(traj.metadata, noise_share=noise))
    return traj


def head(traj, n: int):
    """The first ``n`` samples of ``traj``."""
    return traj.replace(time_s=traj.time_s[:n], states=traj.states[:n], inputs=traj.inputs[:n])


def fit_models(traj, n: int, *, names=MODELS, mlp_seed: int = 0) -> dict:
    """Each model of ``names`` fitted on the first ``n`` samples of ``traj`` (nothing else)."""
    from sindyc_ev.identification import DMDcBaseline, MLPBaseline, SINDyCEstimator

    lv = lvmod.lotka_volterra()
    data = head(traj, n)
    duration = float(data.time_s[-1] - data.time_s[0])
    out = {}
    for name in names:
        if name == "sindyc":
            est = SINDyCEstimator(
                library="poly2",
                dt_s=lvmod.DT_S,
                thresholds=(0.0, 0.01, 0.03, 0.1),
                window_s=min(5.0, max(2 * lvmod.DT_S, 0.25 * duration)),
            )
            out[name] = est.fit(data, system=lv).surrogate_
        elif name == "dmdc":
            out[name] = DMDcBaseline(dt_s=lvmod.DT_S, center=lvmod.EQUILIBRIUM).fit([data], lv)
        elif name == "mlp":
            out[name] = MLPBaseline(hidden=10, dt_s=lvmod.DT_S, seed=mlp_seed).fit([data], lv)
        else:
            raise ValueError(f"unknown model {name!r}; choose from {MODELS}")
    return out


def prediction_error(model, traj, *, t0_s: float = 300.0, t1_s: float | None = None) -> float:
    """Relative RMSE of the free run of ``model`` from the true state at ``t0_s`` under the true forcing.

    ``RMSE(x̂ − x) / std(x)`` over both states and the window ``[t0_s, t1_s]`` (default: to the
    end of ``traj``); ``inf`` if the prediction diverges.
    """
    from sindyc_ev.identification.rollout import rollout, stepper

    t = traj.time_s
    i0 = int(round((t0_s - t[0]) / lvmod.DT_S))
    i1 = t.size if t1_s is None else int(round((t1_s - t[0]) / lvmod.DT_S)) + 1
    x, u = traj.states[i0:i1], traj.inputs[i0:i1]
    pred = rollout(stepper(model), x[0], u[:-1])
    if not np.all(np.isfinite(pred)):
        return math.inf
    return float(np.sqrt(np.mean((pred - x) ** 2)) / np.sqrt(np.mean((x - x.mean(axis=0)) ** 2)))


def data_length_table(
    lengths, *, t_end_s: float = 400.0, t0_s: float = 300.0, noise: float = 0.0, seed: int = 0, names=MODELS
) -> list[dict]:
    """Prediction error of every model against the number of training samples.

    Rows ``{"n_samples", "duration_s", <model>: error, "<model>_fit_s": wall time}``; a model
    that cannot be fitted on so few samples (SINDYc needs twice its 10 library terms) is ``nan``.
    """
    from sindyc_ev.errors import IdentificationError

    run = truth(t_end_s, noise=noise, seed=seed)
    clean = truth(t_end_s) if noise else run
    rows = []
    for n in lengths:
        row = {"n_samples": int(n), "duration_s": float((n - 1) * lvmod.DT_S)}
        for name in names:
            t0 = time.perf_counter()
            try:
                model = fit_models(run, int(n), names=(name,))[name]
                row[name] = prediction_error(model, clean, t0_s=t0_s)
            except IdentificationError:
                row[name] = float("nan")
            row[f"{name}_fit_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def settling_time_s(traj, target, tol: float = 0.01) -> float | None:
    """First time after which every state stays within ``tol`` (relative) of ``target``; None if never."""
    target = np.asarray(target, dtype=float)
    inside = np.all(np.abs(traj.states - target) <= tol * np.abs(target), axis=1)
    for k in range(inside.size):
        if inside[k:].all():
            return float(traj.time_s[k] - traj.time_s[0])
    return None


def mpc_run(
    model, x0, *, duration_s: float = 30.0, horizon_steps: int = lvmod.MPC_HORIZON_STEPS, controller: str = "nmpc"
):
    """The paper's MPC with ``model`` as prediction model on the true system from ``x0``."""
    from sindyc_ev.closed_loop import run_tracking
    from sindyc_ev.control.costs import Reference, TrackingCost
    from sindyc_ev.control.registry import CONTROLLERS
    from sindyc_ev.control.settings import MPCSettings

    lv = lvmod.lotka_volterra()
    eq = lvmod.EQUILIBRIUM
    ref = Reference.constant({"prey": eq[0], "predator": eq[1]}, duration_s)
    cost = TrackingCost(
        ref,
        weights={**lvmod.MPC_STATE_WEIGHT, **lvmod.MPC_INPUT_WEIGHT},
        rate_weights=lvmod.MPC_RATE_WEIGHT,
        limits={"predator": (lvmod.MPC_MIN_PREDATOR, None)},
    )
    settings = MPCSettings(horizon_steps=horizon_steps, dt_s=lvmod.DT_S)
    ctrl = CONTROLLERS.create(controller, model, cost, settings).setup()
    return run_tracking(ctrl, lv, np.asarray(x0, dtype=float), progress=False)


def mpc_table(models: dict, x0, *, duration_s: float = 30.0, horizon_steps: int = lvmod.MPC_HORIZON_STEPS):
    """The closed loop of every model (and of the true system): cost, settling, violations.

    Returns ``(rows, results)``; ``rows[i]["cost"]`` is the paper's
    ``Σ_k (x_k − x_ref)ᵀ Q (x_k − x_ref) + R_u u_k² + R_Δu Δu_k²`` on the plant.
    """
    lv = lvmod.lotka_volterra()
    rows, results = [], {}
    eq = np.array(lvmod.EQUILIBRIUM)
    q = np.array([lvmod.MPC_STATE_WEIGHT[n] for n in lv.state_names])
    for name, model in {"true": lv, **models}.items():
        res = mpc_run(model, x0, duration_s=duration_s, horizon_steps=horizon_steps)
        x, u = res.trajectory.states, res.trajectory.inputs[:-1, 0]
        du = np.diff(np.concatenate([[0.0], u]))
        cost = float(
            np.sum(((x[1:] - eq) ** 2) @ q)
            + lvmod.MPC_INPUT_WEIGHT["u"] * np.sum(u**2)
            + lvmod.MPC_RATE_WEIGHT["u"] * np.sum(du**2)
        )
        rows.append(
            {
                "model": name,
                "cost": cost,
                "settling_time_s": settling_time_s(res.trajectory, eq),
                "final_error_pct": float(100 * np.max(np.abs(x[-1] - eq) / eq)),
                "constraint_violations": res.metrics["constraint_violations"],
                "max_violation": res.metrics["max_violation"].get("predator", 0.0),
                "fallback_steps": res.metrics["fallback_steps"],
                "step_median_ms": res.metrics["step_time_ms"]["median"],
            }
        )
        results[name] = res
    return rows, results
