"""Measurement-noise estimate of logged states, and the regression targets it calls for.

The midpoint pairs (:mod:`.pairing`) regress the rate ``(x[k+1] − x[k]) / dt``: measurement noise
of standard deviation σ on ``x`` adds noise of ``√2·σ / dt`` to every target, which on slow states
(an EV's SOC) is as large as the rate itself and makes the threshold sweep keep the wrong terms. The
weak (integral) form averages it over a window but costs accuracy on clean data. The default of
``identify`` therefore looks at the data first (:func:`choose_derivative`).

**The estimate** (:func:`noise_estimate`), per state: the one-step increments ``Δx[k]`` are
regressed (least squares) on a degree-2 polynomial of the standardised logged states and held
inputs at step k, so that what the inputs and states explain — a force step, a drag term — leaves
the residual ``r[k]``. White measurement noise leaves ``r[k] ≈ e[k+1] − e[k]``, whose first
difference has variance 6σ²; the model error of the polynomial is smooth and mostly cancels in that
difference. So ``σ̂ = MAD(r[k+1] − r[k]) / √6`` (scipy's ``median_abs_deviation``, normal scale:
robust to the few steps where a stop or a saturation breaks the polynomial). It is compared with the
state's variation per step, ``std(Δx)``: the ratio is the noise of a midpoint target relative to the
targets' spread, up to the factor √2.

**The decision** (:func:`choose_derivative`): ``"weak"`` when some learned state's ratio exceeds
:data:`NOISY_RATIO`, else ``"midpoint"`` (the weak form needs the continuous kind; a discrete fit
always keeps the increments).
"""

from __future__ import annotations

import numpy as np

__all__ = ["NOISY_RATIO", "NOISE_DEFINITION", "noise_estimate", "choose_derivative"]

#: A state is noisy when its noise estimate exceeds this share of its variation per step.
NOISY_RATIO = 0.1
#: Rows of the least-squares fit of the estimate, at most (a longer record is strided).
_MAX_FIT_ROWS = 200_000

NOISE_DEFINITION = (
    "sigma: robust estimate of white measurement noise on the state, in its unit: MAD (normal scale) of "
    "the first difference of the residuals of the one-step increments regressed on a degree-2 "
    "polynomial of the logged states and held inputs, divided by sqrt(6); step_std: standard deviation "
    "of the one-step increments; ratio = sigma / step_std; noisy when ratio > noisy_ratio"
)


def _columns(trajectories, state_names):
    """Per trajectory: the logged states' columns (no NaN column: a latent state is not logged)."""
    logged = [
        n
        for n in state_names
        if all(not np.all(np.isnan(tr.states[:, tr.state_names.index(n)])) for tr in trajectories)
    ]
    xs = [tr.states[:, [tr.state_names.index(n) for n in logged]] for tr in trajectories]
    us = [np.asarray(tr.inputs, dtype=float) for tr in trajectories]
    return logged, xs, us


def noise_estimate(trajectories, states=None) -> dict:
    """Noise estimate of each state in ``states`` (default: every logged state) of ``trajectories``.

    Parameters
    ----------
    trajectories : list of Trajectory
        Uniformly sampled, inputs held over each step (as the estimator takes them).
    states : sequence of str, optional
        The states to report (logged ones; a latent, all-NaN state is skipped).

    Returns
    -------
    dict
        ``{state: {"sigma", "step_std", "ratio"}}`` (see :data:`NOISE_DEFINITION`).
    """
    from scipy.stats import median_abs_deviation
    from sklearn.preprocessing import PolynomialFeatures

    trajectories = [tr for tr in trajectories if tr.time_s.size >= 4]
    if not trajectories:
        return {}
    names = tuple(trajectories[0].state_names)
    logged, xs, us = _columns(trajectories, names)
    z = [np.hstack([x[:-1], u[:-1]]) for x, u in zip(xs, us)]
    stacked = np.vstack(z)
    mean, std = stacked.mean(axis=0), stacked.std(axis=0)
    std[~(std > 0)] = 1.0
    poly = PolynomialFeatures(degree=2, include_bias=True).fit(stacked[:1])
    thetas = [poly.transform((zi - mean) / std) for zi in z]
    dxs = [np.diff(x, axis=0) for x in xs]
    theta_all, dx_all = np.vstack(thetas), np.vstack(dxs)
    stride = max(1, theta_all.shape[0] // _MAX_FIT_ROWS)
    coef, *_ = np.linalg.lstsq(theta_all[::stride], dx_all[::stride], rcond=None)
    wanted = [n for n in (states if states is not None else logged) if n in logged]
    out = {}
    for n in wanted:
        j = logged.index(n)
        d_res = np.concatenate([np.diff(dx[:, j] - th @ coef[:, j]) for th, dx in zip(thetas, dxs)])
        sigma = float(median_abs_deviation(d_res, scale="normal") / np.sqrt(6.0))
        step = float(np.std(dx_all[:, j]))
        ratio = sigma / step if step > 0 else (0.0 if sigma == 0 else float("inf"))
        out[n] = {"sigma": sigma, "step_std": step, "ratio": float(ratio)}
    return out


def choose_derivative(trajectories, states, *, kind: str = "continuous", units=None) -> dict:
    """The regression targets the data call for: ``"weak"`` when noisy, ``"midpoint"`` when clean.

    Parameters
    ----------
    trajectories : list of Trajectory
        The training data.
    states : sequence of str
        The learned states (the decision looks at their targets only).
    kind : {"continuous", "discrete"}, default="continuous"
        A discrete fit keeps the increments (``"midpoint"``): the weak form is continuous.
    units : dict, optional
        ``{state: unit}``, recorded beside each estimate.

    Returns
    -------
    dict
        ``{"method", "chosen_by": "noise estimate", "noisy_states", "noisy_ratio", "noise": {state:
        {"sigma", "unit", "step_std", "ratio"}}, "definition", "reason"}``.
    """
    noise = noise_estimate(trajectories, states)
    for n, v in noise.items():
        v["unit"] = (units or {}).get(n, "")
    noisy = [n for n, v in noise.items() if v["ratio"] > NOISY_RATIO]
    worst = max(noise, key=lambda n: noise[n]["ratio"]) if noise else None
    if noisy and kind == "continuous":
        method = "weak"
        reason = f"noisy: {', '.join(noisy)} (noise/step above {NOISY_RATIO:g})"
    elif noisy:
        method = "midpoint"
        reason = f"noisy ({', '.join(noisy)}), but the weak form needs kind='continuous': increments kept"
    else:
        method = "midpoint"
        reason = "clean: every learned state's noise/step " + (
            f"<= {NOISY_RATIO:g} (largest {worst} {noise[worst]['ratio']:.3g})" if worst else "not measurable"
        )
    return {
        "method": method,
        "chosen_by": "noise estimate",
        "reason": reason,
        "noisy_states": noisy,
        "noisy_ratio": NOISY_RATIO,
        "noise": noise,
        "definition": NOISE_DEFINITION,
    }
