"""Extended Kalman filter on the model's compiled step, with CasADi's exact Jacobians.

Prediction ``z ← F(z, u)``, ``P ← A P Aᵀ + Q`` with ``A = ∂F/∂z``; correction with
``C = ∂h/∂z``, the Kalman gain and the Joseph form ``P ← (I − KC) P (I − KC)ᵀ + K R Kᵀ``
(symmetric and positive semi-definite whatever the rounding). The estimate is kept inside
the model's bounds. On a linear model it is the Kalman filter.
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.estimation.base import Estimator

__all__ = ["EKF", "kalman_correct"]


def kalman_correct(z, P, innovation, C, R):
    """The Kalman correction of ``(z, P)`` by ``innovation = y − h(z)`` (Joseph form)."""
    S = C @ P @ C.T + R
    K = np.linalg.solve(S, C @ P).T  # P Cᵀ S⁻¹ (S, P symmetric)
    ikc = np.eye(P.shape[0]) - K @ C
    return z + K @ innovation, ikc @ P @ ikc.T + K @ R @ K.T


class EKF(Estimator):
    """Extended Kalman filter (see the module docstring and :class:`~sindyc_ev.estimation.base.Estimator`)."""

    name = "ekf"

    def _update(self, y, u) -> None:
        _, _, C, y_hat = self.emodel.linearize(self.z, u)
        z, P = kalman_correct(self.z, self.P, y - y_hat, C, self.R)
        self.z, self.P = self.emodel.clip(z), 0.5 * (P + P.T)

    def _predict(self, u) -> None:
        A, z_next, _, _ = self.emodel.linearize(self.z, u)
        self.z = self.emodel.clip(z_next)
        P = A @ self.P @ A.T + self.Q
        self.P = 0.5 * (P + P.T)
