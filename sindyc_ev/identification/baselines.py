"""Baselines for SINDyC: Jacobian linearisation, DMDc and a neural network (MLP).

Every baseline is a :class:`~sindyc_ev.system.BaseSystem` on the full state of
the system it models (the same convention as a surrogate), so rollouts,
metrics and controllers take it unchanged; states with known kinematics follow
them exactly, as in a surrogate.

* :class:`JacobianBaseline` linearises the *true* system at one operating point
  (:meth:`~sindyc_ev.system.BaseSystem.linearize`, continuous, affine).
* :class:`DMDcBaseline` is DMD with control (Proctor, Brunton & Kutz 2016): the
  plain least-squares discrete model ``x[k+1] = A x[k] + B u[k]`` of the learned
  states, no sparsity, no scaling; ``affine=True`` adds a constant, ``center``
  fits deviations from a known equilibrium (as Kaiser et al. 2018 do).
* :class:`MLPBaseline` is a one-hidden-layer network (scikit-learn's
  ``MLPRegressor``, tanh) predicting the one-step increment of the learned
  states from (states, inputs), like the paper's NARX network with one delay;
  its forward pass is also written in CasADi so that NMPC can use it.
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.errors import IdentificationError
from sindyc_ev.system import BaseSystem

__all__ = [
    "LinearModel",
    "JacobianBaseline",
    "DMDcBaseline",
    "MLPBaseline",
    "fit_standardised_mlp",
    "cruise_operating_point",
    "learned_states",
]


def learned_states(system, known_kinematics: bool = True) -> tuple[str, ...]:
    """States a model of ``system`` has to learn: every state but the kinematic ones."""
    if not known_kinematics:
        return tuple(system.state_names)
    return tuple(n for n in system.state_names if n not in system.kinematics)


def cruise_operating_point(model, v_mps: float = 15.0, soc_pct: float = 70.0, temp_c: float | None = None):
    """State and input that hold speed ``v_mps`` (steady traction, no brake, no cooling) of a vehicle.

    Returns
    -------
    x0 : ndarray of shape (n_states,)
    u0 : ndarray of shape (n_inputs,)
    """
    x0 = model.default_x0(soc_pct)
    iv = model.states.index(model.role("speed"))
    ia = model.inputs.index(model.role("traction"))
    x0[iv] = v_mps
    if "temperature" in model.roles and temp_c is not None:
        x0[model.states.index(model.role("temperature"))] = temp_c

    def accel(f):
        u = np.zeros(model.n_inputs)
        u[ia] = f
        return model.rhs(x0, u)[iv]

    from scipy.optimize import brentq

    f0 = brentq(accel, 0.0, 15000.0)
    u0 = np.zeros(model.n_inputs)
    u0[ia] = f0
    return x0, u0


def _copy_metadata(
    model: _LearnedModel, system, name: str, kind: str, dt_s, known_kinematics: bool, substeps: int = 2
) -> None:
    kin = dict(system.kinematics) if known_kinematics else {}
    model._init_metadata(
        name,
        list(zip(system.state_names, system.state_units)),
        list(zip(system.input_names, system.input_units)),
        params=getattr(system, "params", {}),
        state_bounds=system.state_bounds,
        input_bounds=system.input_bounds,
        x0=system.default_x0(),
        kinematics=kin,
        enforced_bounds=system.enforced_bounds,
        scales=system.scales,
        roles=system.roles,
        substeps=substeps,
        dt_s=dt_s,
        column_order=system.column_order,
        disturbances=tuple(getattr(system, "disturbance_names", ())),
    )
    model.kind = kind
    model._source_system = system
    model.learned_state_names = learned_states(system, known_kinematics)
    model._il = np.array(model.states.indices(model.learned_state_names), dtype=int)
    model._kin = [(model.states.index(s), model.states.index(r)) for s, r in model.kinematics.items()]


def full_state(x, learned, il, kin, kind: str, dt_s) -> np.ndarray:
    """The full-state result (numpy) of a model that learns the states ``il`` and knows ``kin``.

    ``learned`` holds the learned states' rates (``kind="continuous"``) or increments
    (``"discrete"``); a known state ``i`` with ``d x_i/dt = x_r`` gets ``x_r``, or the
    trapezoidal step ``x_i + dt/2 (x_r + x_r,next)`` of a discrete model. The one assembly of
    every surrogate and baseline (:func:`full_state_symbolic` is its CasADi twin).
    """
    out = np.empty(x.shape)
    if kind == "continuous":
        out[..., il] = learned
        for i, r in kin:
            out[..., i] = x[..., r]
    else:
        out[..., il] = x[..., il] + learned
        for i, r in kin:
            out[..., i] = x[..., i] + 0.5 * dt_s * (x[..., r] + out[..., r])
    return out


def full_state_symbolic(x, learned, il, kin, kind: str, dt_s):
    """:func:`full_state` on CasADi symbols (``x`` and ``learned`` column vectors)."""
    import casadi as ca

    rows = [x[i] for i in range(x.shape[0])]
    for k, i in enumerate(il):
        rows[int(i)] = learned[k] if kind == "continuous" else x[int(i)] + learned[k]
    for i, r in kin:
        rows[i] = x[r] if kind == "continuous" else x[i] + 0.5 * dt_s * (x[r] + rows[r])
    return ca.vertcat(*rows)


class _LearnedModel(BaseSystem):
    """A model of another system: the default state (and, through :meth:`true_model`, whatever an
    application computes from the system, e.g. the EV's battery energy) are that system's."""

    projects_steps = True

    # set by _copy_metadata
    _source_system: BaseSystem
    learned_state_names: tuple[str, ...]
    _il: np.ndarray
    _kin: list[tuple[int, int]]

    def true_model(self):
        """The system this model was built from."""
        return self._source_system

    def default_x0(self, *args, **kwargs):
        return self._source_system.default_x0(*args, **kwargs)


class LinearModel(_LearnedModel):
    """An affine model on the full state: ``xdot = A x + B u + c`` or ``x[k+1] = A x[k] + B u[k] + c``.

    Parameters
    ----------
    system : BaseSystem
        The system it models (names, units, bounds, kinematics).
    a, b, c : array-like
        Full-state matrices (``(n, n)``, ``(n, m)``, ``(n,)``).
    kind : {"continuous", "discrete"}, default="continuous"
    dt_s : float, optional
        Step of a discrete model (and default step of a continuous one).
    name : str, default="linear"
    """

    def __init__(
        self,
        system,
        a,
        b,
        c,
        *,
        kind: str = "continuous",
        dt_s: float | None = None,
        name: str = "linear",
        substeps: int = 2,
        known_kinematics: bool = True,
    ):
        _copy_metadata(self, system, name, kind, dt_s, known_kinematics, substeps)
        n, m = self.n_states, self.n_inputs
        self.A, self.B, self.c = (np.asarray(v, dtype=float) for v in (a, b, c))
        if self.A.shape != (n, n) or self.B.shape != (n, m) or self.c.shape != (n,):
            raise IdentificationError(
                f"LinearModel needs A ({n}, {n}), B ({n}, {m}), c ({n},); got "
                f"{self.A.shape}, {self.B.shape}, {self.c.shape}"
            )
        self.is_linear = True

    def _evaluate(self, x, u):
        x, u = self._check_xu(x, u)
        return x @ self.A.T + u @ self.B.T + self.c

    def _symbolic(self, x, u):
        import casadi as ca

        return ca.mtimes(ca.DM(self.A), x) + ca.mtimes(ca.DM(self.B), u) + ca.DM(self.c)

    def linearize(self, x0, u0):
        """The model itself (continuous kind); a discrete model's secant rate otherwise."""
        if self.kind == "continuous":
            return self.A.copy(), self.B.copy(), self.c.copy()
        return super().linearize(x0, u0)


class JacobianBaseline(LinearModel):
    """Continuous affine model from the true system's Jacobians at (x0, u0).

    Parameters
    ----------
    model : BaseSystem
        The true system.
    x0, u0 : array-like, optional
        Operating point (full state); default :func:`cruise_operating_point` for a vehicle,
        the default state and mid-range inputs otherwise.
    dt_s : float, default=1.0
    substeps : int, default=2
    """

    def __init__(self, model, x0=None, u0=None, dt_s: float = 1.0, substeps: int = 2):
        if x0 is None or u0 is None:
            if "speed" in model.roles:
                x0, u0 = cruise_operating_point(model)
            else:
                x0, u0 = model.default_x0(), model.nominal_input()
        self.x0, self.u0 = np.asarray(x0, float), np.asarray(u0, float)
        a, b, c = model.linearize(self.x0, self.u0)
        super().__init__(model, a, b, c, kind="continuous", dt_s=dt_s, name="jacobian", substeps=substeps)


class DMDcBaseline(LinearModel):
    """Least-squares linear discrete model of the data (DMD with control).

    Parameters
    ----------
    dt_s : float, default=1.0
    affine : bool, default=False
        Add a constant term (classic DMDc has none).
    center : array-like or None, default=None
        Fit ``x[k+1] − x* = A (x[k] − x*) + B u[k]`` about this (full) state ``x*``
        (Kaiser et al. 2018 use the known equilibrium); ``None``: no shift.
    known_kinematics : bool, default=True
        Kinematic states follow their rate (trapezoid) instead of being fitted.
    """

    def __init__(self, dt_s: float = 1.0, affine: bool = False, center=None, known_kinematics: bool = True):
        self.dt_s = float(dt_s)
        self.affine = affine
        self.center = None if center is None else np.asarray(center, dtype=float)
        self.known_kinematics = known_kinematics

    def fit(self, trajectories, system):
        """Fit on Trajectory objects of ``system`` (all sampled at ``dt_s``); returns self."""
        names = learned_states(system, self.known_kinematics)
        lay = system.states
        il = lay.indices(names)
        shift = np.zeros(system.n_states) if self.center is None else self.center
        xs, us, xn = [], [], []
        for tr in trajectories:
            x = tr.states[:, [tr.state_names.index(n) for n in system.state_names]] - shift
            xs.append(x[:-1, il])
            xn.append(x[1:, il])
            us.append(tr.inputs[:-1])
        x, u, y = np.concatenate(xs), np.concatenate(us), np.concatenate(xn)
        cols = [x, u] + ([np.ones((x.shape[0], 1))] if self.affine else [])
        sol, *_ = np.linalg.lstsq(np.hstack(cols), y, rcond=None)
        nl, nu, n = x.shape[1], u.shape[1], system.n_states
        self.A_ = sol[:nl].T
        self.B_ = sol[nl : nl + nu].T
        self.c_ = sol[nl + nu].copy() if self.affine else np.zeros(nl)
        ad, bd, cd = np.eye(n), np.zeros((n, system.n_inputs)), np.zeros(n)
        ad[il] = 0.0
        ad[np.ix_(il, il)] = self.A_
        bd[il] = self.B_
        cd[il] = self.c_ + shift[il] - ad[il] @ shift
        # kinematic states: x_i[k+1] = x_i[k] + dt/2 (x_r[k] + x_r[k+1])
        kin = [(lay.index(s), lay.index(r)) for s, r in system.kinematics.items()] if self.known_kinematics else []
        for i, r in kin:
            ad[i] = np.eye(n)[i] + 0.5 * self.dt_s * (np.eye(n)[r] + ad[r])
            bd[i] = 0.5 * self.dt_s * bd[r]
            cd[i] = 0.5 * self.dt_s * cd[r]
        super().__init__(
            system, ad, bd, cd, kind="discrete", dt_s=self.dt_s, name="dmdc", known_kinematics=self.known_kinematics
        )
        return self


def fit_standardised_mlp(est, z, y):
    """Fit ``est``'s one-hidden-layer tanh ``MLPRegressor`` (lbfgs; ``est.hidden``, ``alpha``,
    ``max_iter``, ``seed``) on standardised features ``z`` and targets ``y``; sets ``z_mean_``,
    ``z_std_``, ``y_std_``, the weights ``w1_, w2_, b1_, b2_`` and ``n_samples_`` on ``est`` and
    returns the network (a constant column keeps a unit scale)."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor

    est.z_mean_, est.z_std_ = z.mean(axis=0), z.std(axis=0)
    est.z_std_[est.z_std_ == 0] = 1.0
    est.y_std_ = y.std(axis=0)
    est.y_std_[est.y_std_ == 0] = 1.0
    net = MLPRegressor(
        hidden_layer_sizes=(est.hidden,),
        activation="tanh",
        solver="lbfgs",
        alpha=est.alpha,
        max_iter=est.max_iter,
        random_state=est.seed,
        tol=1e-10,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        net.fit((z - est.z_mean_) / est.z_std_, y / est.y_std_)
    (est.w1_, est.w2_), (est.b1_, est.b2_) = net.coefs_, net.intercepts_
    est.n_samples_ = int(z.shape[0])
    return net


class MLPBaseline(_LearnedModel):
    """One-hidden-layer tanh network predicting the increment of the learned states (discrete).

    Parameters
    ----------
    hidden : int, default=10
        Neurons of the hidden layer (the paper's NARX network has 10).
    dt_s : float, default=1.0
    alpha : float, default=1e-4
        L2 penalty of ``MLPRegressor``.
    max_iter : int, default=2000
    seed : int, default=0
    known_kinematics : bool, default=True
    """

    def __init__(
        self,
        hidden: int = 10,
        dt_s: float = 1.0,
        alpha: float = 1e-4,
        max_iter: int = 2000,
        seed: int = 0,
        known_kinematics: bool = True,
    ):
        self.hidden, self.dt_s, self.alpha = int(hidden), float(dt_s), float(alpha)
        self.max_iter, self.seed, self.known_kinematics = int(max_iter), int(seed), known_kinematics

    def fit(self, trajectories, system):
        """Fit on Trajectory objects of ``system``; returns self."""
        _copy_metadata(self, system, "mlp", "discrete", self.dt_s, self.known_kinematics)
        xs, us, dy = [], [], []
        for tr in trajectories:
            x = tr.states[:, [tr.state_names.index(n) for n in system.state_names]]
            xs.append(x[:-1])
            us.append(tr.inputs[:-1])
            dy.append(x[1:, self._il] - x[:-1, self._il])
        x, u, y = np.concatenate(xs), np.concatenate(us), np.concatenate(dy)
        z = np.hstack([x[:, self._il], u])
        self.net_ = fit_standardised_mlp(self, z, y)
        return self

    def _evaluate(self, x, u):
        x, u = self._check_xu(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = np.broadcast_to(x, shape + (self.n_states,))
        u = np.broadcast_to(u, shape + (self.n_inputs,))
        z = (np.concatenate([x[..., self._il], u], axis=-1) - self.z_mean_) / self.z_std_
        incr = (np.tanh(z @ self.w1_ + self.b1_) @ self.w2_ + self.b2_) * self.y_std_
        return full_state(x, incr, self._il, self._kin, "discrete", self.dt_s)

    def _symbolic(self, x, u):
        import casadi as ca

        z = (ca.vertcat(*[x[int(i)] for i in self._il], u) - self.z_mean_) / self.z_std_
        h = ca.tanh(ca.mtimes(ca.DM(self.w1_.T), z) + ca.DM(self.b1_))
        incr = (ca.mtimes(ca.DM(self.w2_.T), h) + ca.DM(self.b2_)) * ca.DM(self.y_std_)
        return full_state_symbolic(x, incr, self._il, self._kin, "discrete", self.dt_s)
