"""SINDyC identification of any system: estimator, rollout validation, baselines, export.

Layout: :mod:`.estimator` (``SINDyCEstimator``, scikit-learn contract, pysindy),
:mod:`.pairing` (checks, held-input pairing, scaling), :mod:`.libraries` (the
library registry), :mod:`.features` (library features in closed form),
:mod:`.expressions` (the safe grammar of feature expressions),
:mod:`.selection` (threshold sweep and choice), :mod:`.surrogate` (``Surrogate``:
the fitted model as numbers, a full-state System), :mod:`.rollout` (fixed-step
RK4 with ZOH inputs), :mod:`.metrics` (NRMSE), :mod:`.baselines` (Jacobian
linearisation, DMDc, MLP), :mod:`.export` (JSON), :mod:`.datasets` (datasets),
:mod:`.pipeline` (fit + validation report), :mod:`sindyc_ev.plots.identification`.
"""

# Names resolve on first access (PEP 562), so that importing one submodule — e.g.
# ``sindyc_ev.identification.export`` to load a surrogate — does not import pysindy,
# scikit-learn or scipy through the estimator.
from sindyc_ev._lazy import lazy_namespace  # noqa: E402

_SOURCES = {
    "sindyc_ev.identification.baselines": (
        "DMDcBaseline",
        "JacobianBaseline",
        "LinearModel",
        "MLPBaseline",
        "cruise_operating_point",
    ),
    "sindyc_ev.identification.datasets": (
        "DATASET_SIZES",
        "IdentificationDataset",
        "dataset_size",
        "generate_dataset",
        "load_dataset",
        "make_trajectory",
        "save_dataset",
    ),
    "sindyc_ev.identification.errors": ("IdentificationError",),
    "sindyc_ev.identification.estimator": ("DEFAULT_THRESHOLDS", "LIBRARIES", "SINDyCEstimator", "SweepPoint"),
    "sindyc_ev.identification.export": ("SCHEMA", "SCHEMA_VERSION", "load_surrogate", "save_surrogate"),
    "sindyc_ev.identification.features": ("ExpressionFeature", "FeatureSpec"),
    "sindyc_ev.identification.metrics": ("evaluate", "mean_window_nrmse", "nrmse"),
    "sindyc_ev.identification.rollout": ("rollout", "stepper", "window_rollouts"),
    "sindyc_ev.identification.surrogate": ("Surrogate",),
}
__getattr__, __dir__, __all__ = lazy_namespace(__name__, _SOURCES, globals())
