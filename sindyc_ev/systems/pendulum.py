"""A forced damped pendulum: the mechanical worked example.

``dθ/dt = ω``, ``dω/dt = −(g/L)·sin θ − c·ω + τ / (m L²)``, with θ from the
downward vertical. The kinematics ``dθ/dt = ω`` are declared known, so
identification learns only the ω equation — but unlike the EV's position, θ
enters the dynamics (through ``sin θ``), so it stays in the library. A
polynomial library approximates ``sin θ``; pysindy's Fourier library (with a
linear polynomial) holds it exactly.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.systems.pendulum import pendulum
>>> pend = pendulum()
>>> float(pend.rhs(np.array([np.pi / 2, 0.0]), np.array([0.0]))[1])
-9.81
"""

from __future__ import annotations

from sindyc_ev import smath as sm
from sindyc_ev.system import System

__all__ = ["pendulum", "PARAMS"]

#: Mass [kg], length [m], gravity [m/s²], viscous damping [1/s].
PARAMS = {"m_kg": 1.0, "l_m": 1.0, "g_mps2": 9.81, "c_per_s": 0.5}


def _rhs(x, u, p):
    theta, omega = x[0], x[1]
    return [
        omega,
        -(p["g_mps2"] / p["l_m"]) * sm.sin(theta) - p["c_per_s"] * omega + u[0] / (p["m_kg"] * p["l_m"] ** 2),
    ]


def pendulum(params: dict | None = None) -> System:
    """The pendulum (states ``theta_rad``, ``omega_radps``; input ``torque_nm`` within ±10 N·m)."""
    p = dict(PARAMS)
    p.update(params or {})
    return System(
        "pendulum",
        states=[("theta_rad", "rad"), ("omega_radps", "rad/s")],
        inputs=[("torque_nm", "N·m")],
        rhs=_rhs,
        params=p,
        input_bounds={"torque_nm": (-10.0, 10.0)},
        state_bounds={"theta_rad": (-3.0, 3.0), "omega_radps": (-8.0, 8.0)},
        x0=[0.0, 0.0],
        kinematics={"theta_rad": "omega_radps"},
        scales={"theta_rad": 1.0, "omega_radps": 1.0, "torque_nm": 5.0},
        default_library="poly3",
        description="forced damped pendulum",
    )
