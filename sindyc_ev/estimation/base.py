"""The estimator interface: ``update(y, u)`` with a measurement, ``predict(u)`` over one step.

A state estimator is built once on a model (a system or a surrogate, usually the controller's
prediction model), the signals it measures and :class:`EstimatorSettings`, then called in the
user's own loop::

    est = make_estimator("ekf", model, ["x_m"], EstimatorSettings(dt_s=0.1)).reset(x0)
    for k in range(n):
        x_hat = est.update(y[k], u_prev)   # filtered estimate x̂[k|k]
        u = controller(x_hat)
        est.predict(u)                     # x̂[k+1|k]

The noise model is discrete: ``w[k] ~ N(0, diag(process_std²))`` is added to the state after each
step of ``dt_s``, ``v[k] ~ N(0, diag(meas_std²))`` to each measurement. With a disturbance model
(:class:`~sindyc_ev.estimation.model.EstimationModel`) the estimate also holds ``d``
(:attr:`Estimator.disturbance`), what offset-free MPC needs.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from sindyc_ev.errors import ParameterError, UsageError
from sindyc_ev.estimation.model import DISTURBANCE_MODELS, EstimationModel

__all__ = ["Estimator", "EstimatorSettings"]


def _check_std(table, what: str) -> dict:
    out = {}
    for k, v in (table or {}).items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ParameterError(f"{what}[{k!r}] must be a finite number >= 0, got {v!r}")
        out[str(k)] = float(v)
    return out


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model and options of the estimators.

    Parameters
    ----------
    dt_s : float, default=1.0
        Sample time (the controller's step).
    meas_std : dict name -> float, optional
        σ of each measured signal's noise, in its unit. Unnamed signals: ``default_rel_std`` × its scale.
    process_std : dict name -> float, optional
        σ of the noise added to each state per step (a disturbance by its name ``d_NAME`` too).
        Unnamed states: ``default_rel_std`` × its scale; unnamed disturbances: see below.
    disturbance : {"none", "output", "input"}, default="none"
        Augmented disturbance model (offset-free MPC).
    disturbance_std : float, default=0.3
        σ of each output disturbance's random walk per step, relative to the σ of the measurement it
        offsets: the ratio sets how fast the estimate follows a changed mismatch whatever the units
        (0.3: a steady-state gain of 0.26, a change followed within about four steps; smaller is
        smoother and slower).
    input_disturbance_rel_std : float, default=1e-3
        σ of each input disturbance's random walk per step, relative to the input's scale.
    initial_rel_std : float, default=1.0
        σ of the initial estimate's error, relative to each signal's scale.
    default_rel_std : float, default=1e-3
        Relative σ of the measured and process noises not named above.
    mhe_horizon : int, default=10
        Moving-horizon estimation: number of past steps in the window.
    max_iter : int, default=100
        Moving-horizon estimation: IPOPT's iteration limit.
    """

    dt_s: float = 1.0
    meas_std: dict = field(default_factory=dict)
    process_std: dict = field(default_factory=dict)
    disturbance: str = "none"
    disturbance_std: float = 0.3
    input_disturbance_rel_std: float = 1e-3
    initial_rel_std: float = 1.0
    default_rel_std: float = 1e-3
    mhe_horizon: int = 10
    max_iter: int = 100

    def __post_init__(self) -> None:
        object.__setattr__(self, "meas_std", _check_std(self.meas_std, "meas_std"))
        object.__setattr__(self, "process_std", _check_std(self.process_std, "process_std"))
        if self.disturbance not in DISTURBANCE_MODELS:
            raise ParameterError(
                f"disturbance must be one of {', '.join(DISTURBANCE_MODELS)}, got {self.disturbance!r}"
            )
        for name in ("dt_s", "disturbance_std", "input_disturbance_rel_std", "initial_rel_std", "default_rel_std"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be a number > 0, got {v!r}")
        for name in ("mhe_horizon", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"{name} must be a positive integer, got {v!r}")


class Estimator(ABC):
    """Base class of the state estimators (:class:`~sindyc_ev.estimation.ekf.EKF`, ``UKF``, ``MHE``).

    Parameters
    ----------
    model : BaseSystem
        The model whose state is estimated (a system or a surrogate).
    measured : sequence of str
        Measured signals (declared outputs or states, in the order of ``y``).
    settings : EstimatorSettings, optional

    Attributes
    ----------
    emodel : EstimationModel
        ``F``, ``h`` and the augmented names.
    Q, R : ndarray
        Process noise (n_z, n_z) and measurement noise (n_y, n_y) covariances.
    z : ndarray (n_z,)
        The current estimate (states and disturbances).
    P : ndarray (n_z, n_z)
        Its covariance.
    failed_updates : int
        Updates whose own method failed and were replaced by a simpler one (MHE: the EKF
        correction where IPOPT failed; 0 for the Kalman filters).
    """

    #: Short name (tables, ``--estimator``).
    name = "estimator"

    def __init__(self, model, measured, settings: EstimatorSettings | None = None):
        settings = EstimatorSettings() if settings is None else settings
        if not isinstance(settings, EstimatorSettings):
            raise ParameterError(f"settings must be an EstimatorSettings, got {type(settings).__name__}")
        self.settings = settings
        self.emodel = EstimationModel(model, measured, settings.dt_s, settings.disturbance)
        self.model = model
        em = self.emodel
        z_scale, y_scale = em.signal_scales()
        self._z_scale = z_scale
        r = settings.default_rel_std * y_scale
        for name, std in settings.meas_std.items():
            if name not in em.measured:
                raise UsageError(f"meas_std names {name!r}, not a measured signal ({', '.join(em.measured)})")
            r[em.measured.index(name)] = std
        if np.any(r <= 0):
            raise UsageError(
                "every measured signal needs a noise σ > 0 for the estimator "
                f"(meas_std of {[n for n, s in zip(em.measured, r) if s <= 0]} is 0)"
            )
        if em.disturbance == "output":
            q_d = settings.disturbance_std * r
        else:
            q_d = settings.input_disturbance_rel_std * z_scale[em.n_x :]
        q = np.concatenate([settings.default_rel_std * z_scale[: em.n_x], q_d])
        for name, std in settings.process_std.items():
            if name not in em.names:
                raise UsageError(
                    f"process_std names {name!r}, not a state or disturbance of the estimator ({', '.join(em.names)})"
                )
            q[em.names.index(name)] = std
        self.Q = np.diag(np.maximum(q, 1e-12) ** 2)
        self.R = np.diag(r**2)
        self._is_reset = False
        self.failed_updates = 0

    # -- interface -----------------------------------------------------------------------------
    def reset(self, x0, P0=None, d0=None) -> Estimator:
        """Start from the model state ``x0`` (disturbances ``d0``, default 0) with covariance ``P0``
        (default: diagonal, ``initial_rel_std`` × each signal's scale)."""
        em = self.emodel
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (em.n_x,) or not np.all(np.isfinite(x0)):
            raise UsageError(f"x0 must be {em.n_x} finite values {em.names[: em.n_x]}, got {x0}")
        d0 = np.zeros(em.n_d) if d0 is None else np.asarray(d0, dtype=float).ravel()
        self.z = np.concatenate([x0, d0])
        if P0 is None:
            P0 = np.diag((self.settings.initial_rel_std * self._z_scale) ** 2)
        P0 = np.asarray(P0, dtype=float)
        if P0.shape != (em.n_z, em.n_z):
            raise UsageError(f"P0 must have shape ({em.n_z}, {em.n_z}), got {P0.shape}")
        self.P = P0.copy()
        self._reset()
        self._is_reset = True
        return self

    def _reset(self) -> None:
        """Clear the subclass's history (nothing by default)."""

    def update(self, y, u) -> np.ndarray:
        """Correct the estimate with the measurement ``y`` taken with input ``u``; return x̂[k|k]."""
        self._check_ready()
        y = np.asarray(y, dtype=float).ravel()
        u = np.asarray(u, dtype=float).ravel()
        if y.shape != (self.emodel.n_y,) or not np.all(np.isfinite(y)):
            raise UsageError(f"y must be {self.emodel.n_y} finite values {self.emodel.measured}, got {y}")
        self._update(y, u)
        return self.x_hat

    def predict(self, u) -> np.ndarray:
        """Propagate the estimate one step of ``dt_s`` under the held input ``u``; return x̂[k+1|k]."""
        self._check_ready()
        self._predict(np.asarray(u, dtype=float).ravel())
        return self.x_hat

    @property
    def is_reset(self) -> bool:
        """:meth:`reset` was called (the estimator has an estimate)."""
        return self._is_reset

    @property
    def x_hat(self) -> np.ndarray:
        """The estimate of the model's states (a copy)."""
        return self.z[: self.emodel.n_x].copy()

    @property
    def state_estimate(self) -> np.ndarray:
        """The estimate of the plant's states: :attr:`x_hat`, plus the output disturbance of each
        measured state (the model state is the plant's minus that offset)."""
        em = self.emodel
        x = self.z[: em.n_x].copy()
        if em.disturbance == "output":
            for j, name in enumerate(em.measured):
                if name in self.model.state_names:
                    x[self.model.states.index(name)] += self.z[em.n_x + j]
        return x

    @property
    def disturbance(self) -> np.ndarray:
        """The estimate of the disturbances (empty without a disturbance model)."""
        return self.z[self.emodel.n_x :].copy()

    def _check_ready(self) -> None:
        if not self._is_reset:
            raise UsageError(f"{type(self).__name__}: call reset(x0) before update() or predict()")

    @abstractmethod
    def _update(self, y: np.ndarray, u: np.ndarray) -> None: ...

    @abstractmethod
    def _predict(self, u: np.ndarray) -> None: ...
