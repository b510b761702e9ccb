"""End-to-end identification: fit, validate against baselines, summarise (used by CLI and benchmark)."""

from __future__ import annotations

import copy
import hashlib
import time
from dataclasses import asdict
from typing import TYPE_CHECKING

import numpy as np

from sindyc_ev.errors import IdentificationError
from sindyc_ev.identification.baselines import DMDcBaseline, JacobianBaseline
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.identification.estimator import SINDyCEstimator
from sindyc_ev.identification.libraries import closed_form_problem, feature_scaling, library_label
from sindyc_ev.identification.metrics import NRMSE_DEFINITION, Persistence, evaluate, noise_floor

if TYPE_CHECKING:
    from sindyc_ev.system import BaseSystem

__all__ = ["identify", "summary_table", "headline", "derivative_record", "REFERENCES", "HEADLINE_DEFINITION"]

#: The reference rows of every metrics table (:mod:`.metrics`): holding the state, and the true
#: model on the noisy measurements (present only for a noisy set of a known system).
REFERENCES = ("persistence", "noise_floor")

HEADLINE_DEFINITION = (
    "NRMSE of the SINDyC surrogate on the test set, as a fraction, per learned state: each test "
    "trajectory normalised by its own range (max - min of the true state over that run), then "
    "averaged over the test trajectories (metrics[...]['mean']); 'window' = rollouts re-started "
    "from the measured state every window_s seconds, 'full' = one free run from each trajectory's "
    "first sample. References on the same footing: 'persistence' holds the window-start (full: "
    "initial) state; 'noise_floor' is the true model started from the noisy measurements and "
    "scored against them (null when the test data are noise-free: the floor is then 0)"
)


def identify(
    dataset: IdentificationDataset,
    *,
    library: str = "poly2",
    kind: str = "continuous",
    inputs_linear: bool = False,
    window_s: float = 20.0,
    progress: bool = False,
    ensemble: int = 0,
    derivative: str = "data",
    uncertainty: bool = True,
    n_jobs: int = 1,
    client=None,
    baseline_cache: dict | None = None,
    **estimator_kw,
):
    """Fit a SINDyC surrogate on ``dataset`` and validate it and the baselines.

    ``derivative`` is the estimator's (default ``"data"``: midpoint pairs on clean data, the weak
    form on noisy data, decided by a noise estimate, :func:`~.noise.choose_derivative`); the other
    ``estimator_kw`` go to :class:`~.estimator.SINDyCEstimator` too.
    ``uncertainty`` adds the closed-form standard errors of the selected coefficients
    (:meth:`~.estimator.SINDyCEstimator.uncertainty`, one least-squares solve per equation);
    ``ensemble=N > 0`` adds ``N`` bagged models (:meth:`~.estimator.SINDyCEstimator.ensemble`,
    N refits). ``n_jobs`` (joblib) or a Dask ``client`` spread the sweep's scoring and the
    ensemble; the numbers are the same as in one process. ``baseline_cache`` (a dict the caller
    keeps) holds the baselines' and references' results by the dataset's content hash
    (:func:`dataset_digest`), the window and the learned states, so fitting several libraries on one
    dataset evaluates them once.

    Returns
    -------
    estimator : SINDyCEstimator
    report : dict
        JSON-ready: fit summary, threshold sweep, ``timing`` (seconds: ``total_s``, ``fit_s``, the
        fit's phases ``fit_*_s``, ``evaluation_s`` (the surrogate, baselines and references
        on the validation and test sets), ``uncertainty_s``, ``ensemble_s``), ``metrics`` (see :func:`~.metrics.evaluate`)
        of the surrogate, the Jacobian baseline, DMDc and the references ``persistence`` and
        ``noise_floor`` (the latter only for sets with measurement noise; ``references`` says
        why one is missing) on the validation and test sets, a compact ``table`` and the
        ``headline`` (:func:`headline`: per-trajectory mean NRMSE on the test set, windows and
        full run), the ``derivative`` used and how it was chosen (:func:`derivative_record`) and
        the ``warnings`` of the fit (e.g. a library fitted knowingly although ill-conditioned).
    """
    t0 = time.perf_counter()
    est = SINDyCEstimator(
        library=library,
        kind=kind,
        inputs_linear=inputs_linear,
        dt_s=dataset.dt_s,
        window_s=window_s,
        derivative=derivative,
        n_jobs=n_jobs,
        **estimator_kw,
    )
    if not isinstance(library, str) and dataset.system is not None:  # refused before the fit, with the reason
        _, library_states, _, _ = est._physics(dataset.system)
        problem = closed_form_problem(library, len(library_states) + dataset.system.n_inputs)
        if problem is not None:
            raise IdentificationError(f"identify: {problem}")
    est.fit(
        dataset.trajectories("train"),
        validation=dataset.trajectories("validation"),
        system=dataset.system,
        progress=progress,
        client=client,
    )
    timing = {"fit_s": est.fit_time_s_, **{f"fit_{k}": v for k, v in est.timing_.items()}}
    model = est.system_
    t_eval = time.perf_counter()
    metrics = {
        "sindyc": {
            role: evaluate(est.surrogate_, getattr(dataset, role), window_s=window_s) for role in ("validation", "test")
        }
    }
    key = (dataset_digest(dataset), float(window_s), tuple(est.learned_state_names_))
    if baseline_cache is not None and key in baseline_cache:
        baselines, reference_metrics = copy.deepcopy(baseline_cache[key])
    else:
        baselines, reference_metrics = _baseline_metrics(dataset, model, est.learned_state_names_, window_s)
        if baseline_cache is not None:
            baseline_cache[key] = copy.deepcopy((baselines, reference_metrics))
    metrics.update(reference_metrics)
    timing["evaluation_s"] = time.perf_counter() - t_eval
    report = {
        "model": dataset.model_name,
        "library": library_label(library),
        "kind": kind,
        "inputs_linear": bool(inputs_linear),
        "dt_s": dataset.dt_s,
        "window_s": window_s,
        "derivative": derivative_record(est),
        "warnings": list(est.warnings_),
        "dataset": dataset.metadata,
        "fit": {
            "fit_time_s": est.fit_time_s_,
            "threshold": est.threshold_,
            "n_samples": est.n_samples_,
            "n_excluded": est.n_excluded_,
            "nonzero_terms": int(np.count_nonzero(est.coef_)),
            "sweep_refit_max_diff": est.sweep_refit_max_diff_,
            "n_features": len(est.feature_names_),
            "zero_features": est.zero_features_,
            "feature_scaling": feature_scaling(est.surrogate_),
            "feature_scaling_note": "features of the system (declared or --features) brought to unit RMS on the "
            "training data before the sparse regression (gain = 1 / RMS; the surrogate file holds the gains): "
            "scaled, never dropped; zero_features are identically zero on the training data (no coefficient)",
            "equations_scaled": est.equations_scaled(),
            "selection": est.selection_data_,
            "selection_criterion": est.selection,
            "learned_states": list(est.learned_state_names_),
        },
        "sweep": [asdict(p) for p in est.sweep_],
        "baselines": baselines,
        "references": _reference_notes(metrics, dataset),
        "metrics": metrics,
        "nrmse_definition": NRMSE_DEFINITION,
    }
    report["table"] = summary_table(metrics)
    if uncertainty:
        t_unc = time.perf_counter()
        report["uncertainty"] = est.uncertainty()
        timing["uncertainty_s"] = time.perf_counter() - t_unc
    if ensemble:
        t_ens = time.perf_counter()
        report["ensemble"] = est.ensemble(int(ensemble), n_jobs=n_jobs, client=client)
        timing["ensemble_s"] = time.perf_counter() - t_ens
    report["headline"] = headline(metrics, window_s=window_s)
    timing["total_s"] = time.perf_counter() - t0
    report["timing"] = {"total_s": timing.pop("total_s"), **timing}
    return est, report


def derivative_record(est) -> dict:
    """How a fitted estimator's regression targets were chosen: ``{"method", "chosen_by", ...}``
    (``"noise estimate"`` with the estimate, ``"validation score"`` with the scores of ``auto``, or
    ``"given"``)."""
    choice = getattr(est, "derivative_choice_", None)
    if est.derivative == "data" and choice is not None:
        return dict(choice)
    if est.derivative == "auto":
        return {"method": est.derivative_, "chosen_by": "validation score", "scores": est.derivative_scores_}
    return {"method": est.derivative_, "chosen_by": "given"}


def dataset_digest(dataset: IdentificationDataset) -> str:
    """SHA-256 of a dataset's content: every trajectory's name, times, states and inputs, and its step."""
    h = hashlib.sha256(repr((dataset.model_name, float(dataset.dt_s))).encode())
    for role in ("train", "validation", "test"):
        for name, tr in getattr(dataset, role):
            h.update(f"{role}:{name}:{tr.states.shape}:{tr.inputs.shape}".encode())
            for a in (tr.time_s, tr.states, tr.inputs):
                h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def _baseline_metrics(dataset: IdentificationDataset, model, learned, window_s: float) -> tuple[dict, dict]:
    """The baselines (the Jacobian linearisation, DMDc) and the references (persistence, noise floor)
    fitted and evaluated on ``dataset``: what does not depend on the library (shared across the
    libraries of a study through ``identify(..., baseline_cache=...)``)."""
    predictors: dict[str, BaseSystem] = {}
    baselines = {}
    try:
        if not getattr(model, "has_model", True):
            raise IdentificationError(f"{model.name} is a data-only system: there is no true model to linearise")
        jac = JacobianBaseline(model, dt_s=dataset.dt_s)
        predictors["jacobian"] = jac
        what = "true model linearised (CasADi AD) at " + (
            "cruise 15 m/s, SOC 70 %" if "speed" in model.roles else "its default state, mid-range inputs"
        )
        baselines["jacobian"] = {"x0": jac.x0.tolist(), "u0": jac.u0.tolist(), "description": what}
    except Exception as exc:  # noqa: BLE001 - a system known only from data has no Jacobian
        baselines["jacobian"] = {"skipped": f"{type(exc).__name__}: {exc}"}
    predictors["dmdc"] = DMDcBaseline(dt_s=dataset.dt_s).fit(dataset.trajectories("train"), model)
    baselines["dmdc"] = {
        "description": "least-squares x[k+1] = A x[k] + B u[k] on the training data, no sparsity, no scaling"
    }
    metrics = {
        name: {role: evaluate(p, getattr(dataset, role), window_s=window_s) for role in ("validation", "test")}
        for name, p in predictors.items()
    }
    metrics.update(_references(dataset, learned, window_s))
    return baselines, metrics


def _references(dataset: IdentificationDataset, learned, window_s: float) -> dict:
    """``{"persistence": {role: result}, "noise_floor": {role: result}}``; a role without
    measurement noise (or a dataset without a known system) has no noise floor."""
    model = _true_system(dataset)
    names = dataset.test[0][1].state_names if dataset.system is None else dataset.system.state_names
    hold = Persistence(names, learned, dataset.dt_s)
    out = {
        "persistence": {
            role: evaluate(hold, getattr(dataset, role), window_s=window_s) for role in ("validation", "test")
        }
    }
    floors = {
        role: noise_floor(model, learned, getattr(dataset, role), window_s=window_s, dt_s=dataset.dt_s)
        for role in ("validation", "test")
    }
    out["noise_floor"] = {role: res for role, res in floors.items() if res is not None}
    return out


def _true_system(dataset: IdentificationDataset):
    """The system the data were simulated with; ``None`` for measured logs or an unknown origin."""
    return None if (dataset.metadata or {}).get("source") == "logs" else dataset.system


def _reference_notes(metrics: dict, dataset: IdentificationDataset) -> dict:
    floor = {
        "description": "the true model started from the noisy measurement (every sample, window "
        "start, first sample) and rolled out, scored against the noisy measurements: "
        "what a perfect model would get on these data",
        "noise_std": {role: res["noise_std"] for role, res in metrics["noise_floor"].items()},
    }
    missing = [r for r in ("validation", "test") if r not in metrics["noise_floor"]]
    if missing:
        why = (
            "measured data: the true system is unknown"
            if _true_system(dataset) is None
            else "no measurement noise recorded (trajectory metadata 'noise_std'): the floor is 0"
        )
        floor["skipped"] = {role: why for role in missing}
    return {
        "persistence": {
            "description": "holds the state: the previous sample (one step), the window "
            "start (windows), the first sample (full run)"
        },
        "noise_floor": floor,
    }


def headline(metrics: dict, *, predictor: str = "sindyc", role: str = "test", window_s: float = 20.0) -> dict:
    """The headline numbers: per-trajectory mean NRMSE (fractions) of ``predictor`` on ``role``,
    window and full run, with the references beside them.

    Returns
    -------
    dict
        ``{"predictor", "group": "mean", "window_s", role: {"window": {state: nrmse}, "full": {...}},
        "persistence": {role: {...}}, "noise_floor": {role: {...}} or None, "definition"}``.
    """

    def two(res):
        g = res["mean"]
        return {h: {s: v["nrmse"] for s, v in g[h].items()} for h in ("window", "full")}

    floor = metrics.get("noise_floor", {}).get(role)
    return {
        "predictor": predictor,
        "group": "mean",
        "window_s": float(window_s),
        role: two(metrics[predictor][role]),
        "persistence": {role: two(metrics["persistence"][role])} if "persistence" in metrics else None,
        "noise_floor": None if floor is None else {role: two(floor)},
        "definition": HEADLINE_DEFINITION,
    }


def summary_table(metrics: dict) -> list[dict]:
    """Rows ``{predictor, set, group, state, one_step, window, window_rel_persistence, full}``.

    One row per predictor (the references ``persistence`` and ``noise_floor`` included), set,
    group (``"pooled"``, ``"mean"``: the per-trajectory mean, then each trajectory) and state.
    """
    rows = []
    for pred, by_role in metrics.items():
        for role, res in by_role.items():
            groups = (
                [("pooled", res["pooled"])]
                + ([("mean", res["mean"])] if "mean" in res else [])
                + list(res.get("trajectories", {}).items())
            )
            for gname, g in groups:
                for state in g["window"]:
                    rows.append(
                        {
                            "predictor": pred,
                            "set": role,
                            "group": gname,
                            "state": state,
                            "one_step": g["one_step"][state]["nrmse"],
                            "window": g["window"][state]["nrmse"],
                            "window_rel_persistence": g["window"][state]["rel_persistence"],
                            "full": g["full"][state]["nrmse"] if g["full"] else None,
                        }
                    )
    return rows
