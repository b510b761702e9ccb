"""The discrete-time model every estimator works on, built from a system or a surrogate.

An estimator sees ``z[k+1] = F(z[k], u[k]) + w[k]`` and ``y[k] = h(z[k], u[k]) + v[k]`` with
``w ~ N(0, Q)``, ``v ~ N(0, R)``. ``F`` is the model's own compiled step
(:meth:`~sindyc_ev.system.BaseSystem.casadi_stepper`, the step the controllers predict with) and
``h`` its declared outputs (:attr:`~sindyc_ev.system.System.casadi_outputs`) or, for a name that is a
state, that state. ``z`` is the model's state, optionally augmented with constant disturbances
(Pannocchia & Rawlings, 2003) so that an estimator also learns the plant–model mismatch:

``"output"``
    one disturbance per measured signal, ``y = h(x, u) + d``;
``"input"``
    one per input, ``x[k+1] = F(x, u + d)``.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev import System
>>> sys = System("lag", states=[("x_m", "m")], inputs=[("u_m", "m")], rhs=lambda x, u, p: [u[0] - x[0]])
>>> em = EstimationModel(sys, ["x_m"], dt_s=0.1, disturbance="output")
>>> em.names, em.n_x, em.n_d
(('x_m', 'd_x_m'), 1, 1)
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from sindyc_ev.errors import UsageError

__all__ = ["DISTURBANCE_MODELS", "EstimationModel", "resolve_measured"]

#: Disturbance models of :class:`EstimationModel` (``"none"``: the model's states alone).
DISTURBANCE_MODELS = ("none", "output", "input")


def resolve_measured(system, names) -> tuple[str, ...]:
    """Full names of the measured signals: declared outputs of ``system``, else states (or unique stems)."""
    if isinstance(names, str):
        names = [n for n in names.split(",")]
    names = [n.strip() for n in names if n.strip()]
    if not names:
        raise UsageError("at least one measured signal is needed (a state or a declared output)")
    out = []
    for n in names:
        outputs = getattr(system, "outputs", ())
        if n in getattr(outputs, "names", ()):
            out.append(n)
            continue
        hits = system.states.matches(n)
        if len(hits) != 1:
            raise UsageError(
                f"measured signal {n!r} is neither a declared output nor a state of {system.name} "
                f"(states: {', '.join(system.state_names)}; outputs: "
                f"{', '.join(getattr(outputs, 'names', ())) or 'none'})"
            )
        out.append(hits[0])
    if len(set(out)) != len(out):
        raise UsageError(f"measured signals repeated: {out}")
    return tuple(out)


def _controls(model) -> tuple:
    """The manipulated inputs of ``model`` (its inputs without the measured disturbances that trail them)."""
    controls = getattr(model, "controls", None)
    return tuple(controls.names) if controls is not None else tuple(model.input_names)


class EstimationModel:
    """``F``, ``h`` and their Jacobians for a model, its measured signals and a disturbance model.

    Parameters
    ----------
    model : BaseSystem
        A system or a surrogate (the controller's prediction model).
    measured : sequence of str
        Measured signals: declared outputs of ``model`` or state names (unique stems allowed).
    dt_s : float
        Sample time of the estimator (the controller's step).
    disturbance : {"none", "output", "input"}, default="none"
        Augmented constant disturbances (see the module docstring).

    Attributes
    ----------
    names : tuple of str
        Names of ``z``: the model's states, then ``d_<signal>`` per disturbance.
    n_x, n_d, n_z, n_y : int
    lower, upper : ndarray (n_z,)
        Bounds of ``z``: the model's state and enforced bounds (disturbances are free).
    """

    def __init__(self, model, measured, dt_s: float, disturbance: str = "none"):
        if disturbance not in DISTURBANCE_MODELS:
            raise UsageError(f"disturbance must be one of {', '.join(DISTURBANCE_MODELS)}, got {disturbance!r}")
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise UsageError(f"dt_s must be > 0, got {dt_s}")
        self.model, self.dt_s, self.disturbance = model, float(dt_s), disturbance
        self.measured = resolve_measured(model, measured)
        self.n_x, self.n_y = model.n_states, len(self.measured)
        if disturbance == "output":
            d_names = tuple(f"d_{n}" for n in self.measured)
        elif disturbance == "input":  # on the manipulated inputs (a measured disturbance is known)
            d_names = tuple(f"d_{n}" for n in _controls(model))
        else:
            d_names = ()
        self.n_d = len(d_names)
        self.n_z = self.n_x + self.n_d
        self.names = tuple(model.state_names) + d_names
        lo, hi = model.bounds_arrays("state")
        elo, ehi = model.bounds_arrays("enforced")
        self.lower = np.concatenate([np.maximum(lo, elo), np.full(self.n_d, -np.inf)])
        self.upper = np.concatenate([np.minimum(hi, ehi), np.full(self.n_d, np.inf)])

    def _symbolic(self):
        import casadi as ca

        z = ca.SX.sym("z", self.n_z)
        u = ca.SX.sym("u", self.model.n_inputs)
        # explicit rows: CasADi slices a 1 × 1 symbol past its end into a 1 × 0 row, not 0 × 1
        x = ca.vertcat(*[z[i] for i in range(self.n_x)])
        d = ca.vertcat(*[z[i] for i in range(self.n_x, self.n_z)]) if self.n_d else ca.SX(0, 1)
        step = self.model.casadi_stepper(self.dt_s)
        n_meas = self.model.n_inputs - self.n_d  # measured disturbances trail u and get no d
        u_eff = u + ca.vertcat(d, ca.SX.zeros(n_meas)) if self.disturbance == "input" else u
        z_next = ca.vertcat(step(x, u_eff), d)
        outputs = None
        rows = []
        for n in self.measured:
            if n in self.model.state_names:
                rows.append(x[self.model.states.index(n)])
            else:
                if outputs is None:
                    outputs = self.model.casadi_outputs(x, u)
                    outputs = outputs if isinstance(outputs, (list, tuple)) else [outputs]
                rows.append(outputs[self.model.outputs.index(n)])
        y = ca.vertcat(*rows)
        if self.disturbance == "output":
            y = y + d
        return ca, z, u, z_next, y

    @cached_property
    def functions(self):
        """CasADi ``F(z, u) -> z_next``, ``h(z, u) -> y`` and ``J(z, u) -> (dF/dz, z_next, dh/dz, y)``."""
        ca, z, u, z_next, y = self._symbolic()
        f = ca.Function("F_est", [z, u], [z_next], ["z", "u"], ["z_next"])
        h = ca.Function("h_est", [z, u], [y], ["z", "u"], ["y"])
        jac = ca.Function("J_est", [z, u], [ca.jacobian(z_next, z), z_next, ca.jacobian(y, z), y])
        return f, h, jac

    def step(self, z, u) -> np.ndarray:
        """``F(z, u)`` (numpy)."""
        return np.asarray(self.functions[0](z, u), dtype=float).ravel()

    def output(self, z, u) -> np.ndarray:
        """``h(z, u)`` (numpy)."""
        return np.asarray(self.functions[1](z, u), dtype=float).ravel()

    def linearize(self, z, u) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(dF/dz, F(z, u), dh/dz, h(z, u))`` at ``(z, u)`` by CasADi AD."""
        a, zn, c, y = self.functions[2](z, u)
        return (
            np.array(a, dtype=float),
            np.asarray(zn, dtype=float).ravel(),
            np.array(c, dtype=float),
            np.asarray(y, dtype=float).ravel(),
        )

    def clip(self, z) -> np.ndarray:
        """``z`` onto :attr:`lower`, :attr:`upper`."""
        return np.clip(z, self.lower, self.upper)

    def signal_scales(self) -> tuple[np.ndarray, np.ndarray]:
        """Typical magnitudes of ``z`` and of ``y`` (the model's :attr:`scales`, 1 where none)."""
        m = self.model
        xs = m.scale_vector(m.state_names)
        ys = np.array([m.scales.get(n, 1.0) for n in self.measured])
        if self.disturbance == "output":
            ds = ys
        elif self.disturbance == "input":
            ds = m.scale_vector(_controls(m))
        else:
            ds = np.empty(0)
        return np.concatenate([xs, ds]), ys
