"""Moving-horizon estimation: a least-squares fit of the last steps, with an arrival cost, by IPOPT.

At step ``k`` the window holds the measurements ``y[j..k]`` (``j = max(0, k − N)``, ``N`` =
``settings.mhe_horizon``) and the inputs between them. MHE solves::

    min  ‖z_j − z̄_j‖²_{P_j⁻¹} + Σ_{i=j}^{k−1} ‖z_{i+1} − F(z_i, u_i)‖²_{Q⁻¹} + Σ_{i=j}^{k} ‖y_i − h(z_i, u_i)‖²_{R⁻¹}
    s.t. lower ≤ z_i ≤ upper

and returns ``z_k``. The arrival cost ``(z̄_j, P_j)`` is the *filtering update* (Rao, Rawlings &
Lee, 2001): the one-step prediction from the MHE's own estimate at ``j − 1`` with the EKF's
covariance recursion along the MHE's estimates, so on a linear model without active bounds the
estimate is the Kalman filter's. One NLP is built per window length (at most ``N + 1``, on first
use) with CasADi, on the model's compiled step, in variables scaled by the signals' magnitudes, and
solved by IPOPT to a tolerance of 1e-8 (at 1e-10 it stopped on a third of a Duffing run's windows with
a search direction too small). A step IPOPT fails falls back to the EKF correction and is counted
(:attr:`MHE.failed_updates`).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from sindyc_ev.estimation.base import Estimator
from sindyc_ev.estimation.ekf import kalman_correct

__all__ = ["MHE"]


class MHE(Estimator):
    """Moving-horizon estimator (see the module docstring).

    Attributes
    ----------
    failed_updates : int
        Updates whose NLP IPOPT did not solve (the EKF correction was used instead).
    last_status : str
        IPOPT's return status of the last update.
    """

    name = "mhe"

    def __init__(self, model, measured, settings=None):
        super().__init__(model, measured, settings)
        self._solvers: dict = {}
        self._qi = np.linalg.cholesky(np.linalg.inv(self.Q)).T  # ‖w‖²_{Q⁻¹} = ‖qi w‖²
        self._ri = np.linalg.cholesky(np.linalg.inv(self.R)).T
        self._scale = np.where(np.isfinite(self._z_scale) & (self._z_scale > 0), self._z_scale, 1.0)
        self._n_u = model.n_inputs
        self.last_status = ""

    def _reset(self) -> None:
        n = self.settings.mhe_horizon + 1
        self._priors = deque([(self.z.copy(), self.P.copy())], maxlen=n)  # (z̄_i, P_i) of the window's times
        self._y: deque[np.ndarray | None] = deque(maxlen=n)  # measurements (None: none at that time)
        self._um: deque[np.ndarray] = deque(maxlen=n)  # input at each measurement
        self._ua: deque[np.ndarray] = deque(maxlen=n - 1)  # input applied after each time
        self._measured_now = False
        self._guess: np.ndarray | None = None

    # -- the NLP of a window of `length` times ---------------------------------------------------
    def _solver(self, length: int):
        if length in self._solvers:
            return self._solvers[length]
        import casadi as ca

        em = self.emodel
        nz, ny, nu = em.n_z, em.n_y, self._n_u
        f, h, _ = em.functions
        s = ca.DM(self._scale)
        Xs = ca.SX.sym("X", nz, length)
        prior = ca.SX.sym("prior", nz)
        prior_l = ca.SX.sym("prior_l", nz, nz)  # ‖e‖²_{P⁻¹} = ‖prior_l e‖²
        Y = ca.SX.sym("Y", ny, length)
        UM = ca.SX.sym("UM", nu, length)
        UA = ca.SX.sym("UA", nu, max(length - 1, 1))
        W = ca.SX.sym("W", length)  # 1 where a measurement exists
        X = ca.diag(s) @ Xs
        e0 = prior_l @ (X[:, 0] - prior)
        J = ca.sumsqr(e0)
        qi, ri = ca.DM(self._qi), ca.DM(self._ri)
        for i in range(length):
            J += W[i] * ca.sumsqr(ri @ (Y[:, i] - h(X[:, i], UM[:, i])))
            if i + 1 < length:
                J += ca.sumsqr(qi @ (X[:, i + 1] - f(X[:, i], UA[:, i])))
        p = ca.vertcat(prior, ca.vec(prior_l), ca.vec(Y), ca.vec(UM), ca.vec(UA), W)
        nlp = {"x": ca.vec(Xs), "f": J, "p": p}
        opts: dict = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": self.settings.max_iter,
            "ipopt.tol": 1e-8,
        }
        solver = ca.nlpsol(f"mhe_{length}", "ipopt", nlp, opts)
        self._solvers[length] = solver
        return solver

    # -- interface ---------------------------------------------------------------------------------
    def _update(self, y, u) -> None:
        if self._measured_now:  # a second measurement of the same time replaces the first
            self._y.pop()
            self._um.pop()
        self._y.append(y.copy())
        self._um.append(u.copy())
        self._measured_now = True
        z_prior, P_prior = self._priors[-1]
        z_est = self._solve_window()
        _, _, C, y_hat = self.emodel.linearize(z_prior if z_est is None else z_est, u)
        if z_est is None:  # the NLP failed: the EKF correction of the prior
            self.failed_updates += 1
            z_est, _ = kalman_correct(z_prior, P_prior, y - y_hat, C, self.R)
        _, P = kalman_correct(z_prior, P_prior, np.zeros(y.size), C, self.R)
        self.z, self.P = self.emodel.clip(z_est), 0.5 * (P + P.T)

    def _solve_window(self) -> np.ndarray | None:
        em = self.emodel
        length = len(self._y)
        z0, P0 = self._priors[0]
        prior_l = np.linalg.cholesky(np.linalg.inv(0.5 * (P0 + P0.T))).T
        ys = np.column_stack([np.zeros(em.n_y) if v is None else v for v in self._y])
        um = np.column_stack(list(self._um))
        ua = np.column_stack(list(self._ua)[-(length - 1) :]) if length > 1 else np.zeros((self._n_u, 1))
        w = np.array([0.0 if v is None else 1.0 for v in self._y])
        p = np.concatenate(
            [z0, prior_l.ravel(order="F"), ys.ravel(order="F"), um.ravel(order="F"), ua.ravel(order="F"), w]
        )
        guess = self._guess_for(length, z0)
        lo = np.tile(em.lower / self._scale, length)
        hi = np.tile(em.upper / self._scale, length)
        solver = self._solver(length)
        sol = solver(x0=guess, p=p, lbx=lo, ubx=hi)
        stats = solver.stats()
        self.last_status = str(stats.get("return_status", ""))
        xs = np.asarray(sol["x"], dtype=float).ravel()
        if not stats.get("success", False) or not np.all(np.isfinite(xs)):
            self._guess = None
            return None
        X = xs.reshape(length, em.n_z) * self._scale
        self._guess = X
        return X[-1].copy()

    def _guess_for(self, length: int, z0: np.ndarray) -> np.ndarray:
        """The previous window's solution shifted onto this one (the prior where there is none)."""
        rows = [] if self._guess is None else list(self._guess)
        if self._guess is not None and len(rows) >= length:  # the window slid by one
            rows = rows[1:]
        while len(rows) < length:
            rows.append(self._priors[-1][0] if rows or self._guess is not None else z0)
        rows = rows[:length]
        return (np.array(rows) / self._scale).ravel()

    def _predict(self, u) -> None:
        if not self._measured_now:  # a time without a measurement
            self._y.append(None)
            self._um.append(u.copy())
        A, z_next, _, _ = self.emodel.linearize(self.z, u)
        P = A @ self.P @ A.T + self.Q
        self.z, self.P = self.emodel.clip(z_next), 0.5 * (P + P.T)
        self._ua.append(u.copy())
        self._priors.append((self.z.copy(), self.P.copy()))
        self._measured_now = False
