"""An upright inverted pendulum on a cart: a System defined in the tests, not registered in the package.

States: cart position ``x_m``, cart velocity ``v_mps``, pole angle ``theta_rad`` (from the upright
vertical, positive in the direction of +x) and angular rate ``omega_radps``; input: the force on the
cart ``f_n``. A point mass ``m`` on a massless rod of length ``l`` on a cart of mass ``M``
(Lagrange's equations, no friction but a small viscous drag ``b`` on the cart)::

    ẍ = (F − b v + m sin θ (l ω² − g cos θ)) / (M + m sin² θ)
    θ̈ = (g sin θ − ẍ cos θ) / l

The upright equilibrium is unstable (a real eigenvalue near √(g (M + m) / (M l)) ≈ 4.7 rad/s) and
the cart position is a free integrator: open-loop excitation cannot keep it inside its bounds.
Loaded by the CLI as ``--system tests/systems/cartpole.py:cartpole``.
"""

from __future__ import annotations

from sindyc_ev import smath as sm
from sindyc_ev.system import System

#: Cart mass [kg], pole mass [kg], rod length [m], gravity [m/s²], cart drag [N·s/m].
PARAMS = {"cart_kg": 1.0, "pole_kg": 0.1, "l_m": 0.5, "g_mps2": 9.81, "b_nspm": 0.1}


def _rhs(x, u, p):
    v, theta, omega = x[1], x[2], x[3]
    s, c = sm.sin(theta), sm.cos(theta)
    m, rod, g = p["pole_kg"], p["l_m"], p["g_mps2"]
    acc = (u[0] - p["b_nspm"] * v + m * s * (rod * omega**2 - g * c)) / (p["cart_kg"] + m * s**2)
    return [v, acc, omega, (g * s - acc * c) / rod]


def cartpole(params: dict | None = None) -> System:
    """The upright cart-pole (force within ±10 N, |θ| < 0.6 rad, |x| < 2 m)."""
    p = dict(PARAMS)
    p.update(params or {})
    return System(
        "cartpole",
        states=[("x_m", "m"), ("v_mps", "m/s"), ("theta_rad", "rad"), ("omega_radps", "rad/s")],
        inputs=[("f_n", "N")],
        rhs=_rhs,
        params=p,
        input_bounds={"f_n": (-10.0, 10.0)},
        state_bounds={
            "x_m": (-2.0, 2.0),
            "v_mps": (-3.0, 3.0),
            "theta_rad": (-0.6, 0.6),
            "omega_radps": (-4.0, 4.0),
        },
        x0=[0.0, 0.0, 0.0, 0.0],
        kinematics={"x_m": "v_mps", "theta_rad": "omega_radps"},
        ignorable=("x_m",),
        scales={"x_m": 1.0, "v_mps": 1.0, "theta_rad": 0.2, "omega_radps": 1.0, "f_n": 5.0},
        default_library="poly3",
        description="upright inverted pendulum on a cart",
    )
