"""Lotka–Volterra predator–prey dynamics with control, after Kaiser, Kutz & Brunton (2018).

``d(prey)/dt = a·prey − b·prey·predator``,
``d(predator)/dt = d·prey·predator − g·predator + u``: the control adds to
(or removes from) the predator population. With ``a = 0.5``, ``b = 0.025``,
``d = 0.005``, ``g = 0.5`` the unforced system circles the coexistence
equilibrium ``(g/d, a/b) = (100, 20)``, which the controllers stabilise.

The training forcing of the paper (:func:`kaiser_forcing`) is a squared
Schroeder-phased multisine, ``u = 5 (Σ_{i=1..8} √(2/8) cos(2π i t / 20 + θ_i))²``
with ``θ_i = (2π/8)·i(i+1)/2``, sampled at ``dt = 0.1`` from ``x0 = (60, 50)``;
the MPC of the paper uses a horizon of 10 steps, ``Q = diag(1, 1)``,
``R_u = R_Δu = 0.5``, ``−20 ≤ u ≤ 20`` and ``predator ≥ 10`` (constants below).

Reference: E. Kaiser, J. N. Kutz, S. L. Brunton, "Sparse identification of
nonlinear dynamics for model predictive control in the low-data limit",
Proc. R. Soc. A 474:20180335 (2018); the setup follows the authors' code
(github.com/eurika-kaiser/SINDY-MPC, ``EX_LOTKA_VOLTERRA``).

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.systems.lotka_volterra import lotka_volterra, EQUILIBRIUM
>>> lv = lotka_volterra()
>>> lv.rhs(np.array(EQUILIBRIUM), np.array([0.0])).tolist()
[0.0, 0.0]
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.system import FitHints, System

__all__ = [
    "lotka_volterra",
    "kaiser_forcing",
    "PARAMS",
    "EQUILIBRIUM",
    "X0",
    "DT_S",
    "MPC_HORIZON_STEPS",
    "MPC_STATE_WEIGHT",
    "MPC_INPUT_WEIGHT",
    "MPC_RATE_WEIGHT",
    "MPC_INPUT_BOUNDS",
    "MPC_MIN_PREDATOR",
    "EXCITATION_BOUNDS",
]

#: Parameters of the paper.
PARAMS = {"a": 0.5, "b": 0.025, "d": 0.005, "g": 0.5}
#: The coexistence equilibrium (g/d, a/b).
EQUILIBRIUM = (PARAMS["g"] / PARAMS["d"], PARAMS["a"] / PARAMS["b"])
#: Initial state of the training run, and the sample time.
X0 = (60.0, 50.0)
DT_S = 0.1
#: The paper's MPC: horizon (steps of DT_S), weights, input bounds and the predator floor.
MPC_HORIZON_STEPS = 10
MPC_STATE_WEIGHT = {"prey": 1.0, "predator": 1.0}
MPC_INPUT_WEIGHT = {"u": 0.5}
MPC_RATE_WEIGHT = {"u": 0.5}
MPC_INPUT_BOUNDS = (-20.0, 20.0)
MPC_MIN_PREDATOR = 10.0
#: The range of designed excitation (``identify-data``): ``u ≥ 0`` as the paper's forcing, so that
#: both populations stay positive (a negative ``u`` could remove predators that do not exist).
EXCITATION_BOUNDS = (0.0, 20.0)


def _rhs(x, u, p):
    prey, predator = x[0], x[1]
    return [p["a"] * prey - p["b"] * prey * predator, p["d"] * prey * predator - p["g"] * predator + u[0]]


def lotka_volterra(params: dict | None = None) -> System:
    """The Lotka–Volterra system with control (states ``prey``, ``predator``; input ``u``).

    Parameters
    ----------
    params : dict, optional
        ``a, b, d, g``; default :data:`PARAMS`.
    """
    p = dict(PARAMS)
    p.update(params or {})
    return System(
        "lotka-volterra",
        states=[("prey", "-"), ("predator", "-")],
        inputs=[("u", "-")],
        rhs=_rhs,
        params=p,
        input_bounds={"u": MPC_INPUT_BOUNDS},
        state_bounds={"prey": (0.0, None), "predator": (0.0, None)},
        x0=list(X0),
        fit_hints=FitHints(excitation_bounds={"u": EXCITATION_BOUNDS}),
        scales={"prey": 100.0, "predator": 20.0, "u": 10.0},
        default_library="poly2",
        description="Lotka-Volterra predator-prey with control on the predator",
    )


def kaiser_forcing(time_s) -> np.ndarray:
    """The paper's training input: a squared Schroeder-phased multisine (``u ≥ 0``)."""
    t = np.asarray(time_s, dtype=float)
    i = np.arange(1, 9)
    theta = (2.0 * np.pi / 8.0) * i * (i + 1) / 2.0
    s = np.sum(np.sqrt(2.0 / 8.0) * np.cos(2.0 * np.pi * np.outer(t, i) / 20.0 + theta), axis=1)
    return 5.0 * s**2
