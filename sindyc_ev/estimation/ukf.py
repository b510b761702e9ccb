"""Unscented Kalman filter: sigma points through the model's compiled step and outputs.

Scaled unscented transform (Julier, 2002; Wan & van der Merwe, 2000) with ``alpha``,
``beta``, ``kappa``: ``2n + 1`` points ``z ± columns of chol((n + λ) P)``, ``λ = α²(n + κ) − n``.
The defaults (α = 1, β = 2, κ = 0) keep every mean weight ≥ 0. Sigma points are drawn again
from the predicted mean and covariance before a correction; the estimate is kept inside the
model's bounds. On a linear model it is the Kalman filter.
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.errors import ParameterError
from sindyc_ev.estimation.base import Estimator

__all__ = ["UKF", "unscented_weights"]


def unscented_weights(n: int, alpha: float, beta: float, kappa: float):
    """``(λ, mean weights, covariance weights)`` of the scaled unscented transform in ``n`` dimensions."""
    lam = alpha**2 * (n + kappa) - n
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1.0 - alpha**2 + beta
    return lam, wm, wc


class UKF(Estimator):
    """Unscented Kalman filter (see the module docstring).

    Parameters
    ----------
    model, measured, settings
        As :class:`~sindyc_ev.estimation.base.Estimator`.
    alpha : float, default=1.0
        Spread of the sigma points.
    beta : float, default=2.0
        Prior knowledge of the distribution (2: Gaussian).
    kappa : float, default=0.0
        Secondary scaling.
    """

    name = "ukf"

    def __init__(self, model, measured, settings=None, *, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0):
        super().__init__(model, measured, settings)
        n = self.emodel.n_z
        if not (alpha > 0 and n + kappa > 0):
            raise ParameterError(f"UKF needs alpha > 0 and n + kappa > 0, got alpha={alpha}, kappa={kappa}")
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)
        self._lam, self._wm, self._wc = unscented_weights(n, alpha, beta, kappa)
        f, h, _ = self.emodel.functions
        self._f_map, self._h_map = f.map(2 * n + 1), h.map(2 * n + 1)

    def _sigma_points(self) -> np.ndarray:
        n = self.emodel.n_z
        S = np.linalg.cholesky((n + self._lam) * 0.5 * (self.P + self.P.T) + 1e-14 * np.eye(n))
        return np.hstack([self.z[:, None], self.z[:, None] + S, self.z[:, None] - S])  # (n, 2n + 1)

    def _moments(self, pts):
        mean = pts @ self._wm
        dev = pts - mean[:, None]
        return mean, (dev * self._wc) @ dev.T, dev

    def _predict(self, u) -> None:
        pts = np.array(self._f_map(self._sigma_points(), np.tile(u[:, None], (1, self._wm.size))), dtype=float)
        mean, P, _ = self._moments(pts)
        self.z, self.P = self.emodel.clip(mean), P + self.Q

    def _update(self, y, u) -> None:
        sig = self._sigma_points()
        ys = np.array(self._h_map(sig, np.tile(u[:, None], (1, self._wm.size))), dtype=float)
        y_mean, Pyy, dy = self._moments(ys)
        dz = sig - self.z[:, None]
        Pzy = (dz * self._wc) @ dy.T
        K = np.linalg.solve(Pyy + self.R, Pzy.T).T
        P = self.P - K @ (Pyy + self.R) @ K.T
        self.z, self.P = self.emodel.clip(self.z + K @ (y - y_mean)), 0.5 * (P + P.T)
