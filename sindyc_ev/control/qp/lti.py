"""The LTI prediction of the QP controllers ``qp``, ``qp-osqp``, ``qp-daqp``."""

from __future__ import annotations

import casadi as ca
import numpy as np

from sindyc_ev.control.qp.assembly import discrete_affine

__all__ = ["LTIModel"]


class LTIModel:
    """ZOH-discretised linear model: exact for a linear model (a linear surrogate), the Jacobian
    linearisation at the cost's operating point (or the model's default state) otherwise (the registry's
    :func:`~sindyc_ev.control.registry.make_controller` refuses a nonlinear model for ``qp``)."""

    #: Give out-of-reach soft-limit rows infinite bounds
    #: (:meth:`~.assembly.SparseQPController._screen_soft_rows`): an ADMM iteration pays for every
    #: finite row; an active-set method never adds an inactive one.
    _screen_unreachable = True

    def _prepare_model(self):
        m = self.model
        op = self.cost.operating_point()
        x_op, u_op = (m.default_x0(), self._u_prev) if op is None else op
        ad, bd, cd = discrete_affine(m, x_op, u_op, self.settings.dt_s)
        h = self.settings.horizon_steps
        self._ad, self._bd, self._cd = ad, bd, cd
        # c̃ = (A x_ref + c − x_ref) / scale with x_ref = mask ∘ x: an affine map of the measured x
        self._c_gain = (ad - np.eye(ad.shape[0])) * self._offset_mask[None, :] / self.x_scale[:, None]
        self._c_offset = cd / self.x_scale
        self._a_scaled, self._b_scaled, _ = self._scaled_stage_matrices(
            ad[None], bd[None], cd[None], np.zeros(ad.shape[0])
        )
        self._reach_maps = self._lti_reach_maps(self._a_scaled[0], self._b_scaled[0], h)
        self._a_scaled = np.repeat(self._a_scaled, h, 0)
        self._b_scaled = np.repeat(self._b_scaled, h, 0)

    def _lti_reach_maps(self, a, b, h):
        """(Φ, S, R, m) with the reachable box of stage k = Φ_k x̃_0 + S_k c̃ + m_k ± R_k: Φ_k = Ã^k,
        S_k = Σ_{j<k} Ã^j, m_k = S_k B̃ ũ_mid, R_k = Σ_{j<k} |Ã^j B̃| ũ_half (exact for box inputs)."""
        box = self._input_box()
        if box is None:
            return None
        umid, uhalf = box
        powers = [np.eye(a.shape[0])]
        for _ in range(h):
            powers.append(a @ powers[-1])
        phi = np.stack(powers[1:])
        s_cum = np.cumsum(np.stack(powers[:-1]), axis=0)
        radius = np.cumsum(np.stack([np.abs(p @ b) @ uhalf for p in powers[:-1]]), axis=0)
        return phi, s_cum, radius, s_cum @ (b @ umid)

    def _stage_affine(self, x):
        """No per-step model input: c̃ = G x + c̃_0, the same at every stage."""
        c = ca.mtimes(ca.DM(self._c_gain), x) + ca.DM(self._c_offset)
        return [], [], [c] * self.settings.horizon_steps

    def _step_data(self, x, t_s):
        """Scaled dynamics and q, l, u of the step at ``t_s`` from measured ``x``."""
        data = self.cost.data(t_s, x, self._u_prev)
        q, lo, up = self._step_vectors(x, data)
        if self._reach_maps is not None and self._screen_unreachable:
            phi, s_cum, radius, m = self._reach_maps
            nx = self.lay.nx
            c = lo[self.r_dyn : self.r_dyn + nx]  # (the dynamics rows' bounds are c̃)
            self._screen_soft_rows((phi @ lo[:nx] + s_cum @ c + m, radius), lo, up)
        return self._a_scaled, self._b_scaled, q, lo, up
