"""Data-only systems of the shipped benchmarks, ready for ``identify --system FILE.py:NAME``.

``tanks`` (Cascaded Tanks) and ``emps`` (EMPS) are :class:`~sindyc_ev.system.System` objects with
``rhs=None``: names, units, bounds and the features the physics suggests, no equations. A state that
has no column in the logs is latent and fitted by simulation (``identify --fit simulation``, the
default then). Copy this file and edit it for a plant of your own::

    sindyc-ev identify --system $(python -c "import sindyc_ev.data.systems as m; print(m.__file__)"):tanks \\
        --csv est.csv --test val.csv --out runs/tanks

* ``tanks``: the upper level ``h1_v`` is latent, the lower level ``h2_v`` is the sensor's (0–10 V).
  Both tanks overflow at the top, so both levels are kept within 0–10 V (``enforced_bounds``; the
  latent level's scale is then that of the sensor's), Torricelli's law makes each outflow
  ~ sqrt(level) (:data:`TANK_FEATURES`), and the upper tank's overflow spills the pump's inflow
  while it is full (:data:`TANK_SPILL`, a smooth gate of h1 times u). The fit is restricted to the
  physical structure (:data:`TANK_SUPPORT`): dh1 = a·u − b·sqrt(h1) − c·spill,
  dh2 = d + e·sqrt(h1) − f·sqrt(h2) + f2·h2 + g·spill (d: the sensor's offset; the lower tank's outflow a
  two-term orifice law), the flows' coefficients kept to their physical signs (:data:`TANK_SIGNS`:
  a, b, c, e, f, g ≥ 0 as written). The gate's level and width were chosen on the validation block of the training
  record (``benchmarks/tanks_overflow_grid.py``), and so was the structure, among Torricelli's outflows
  (:data:`TANK_SUPPORT_TORRICELLI`) and either tank's outflow two-term, and so were the signs
  (``benchmarks/bench_real.py``).
* ``emps``: the position ``qm_m`` is measured, the velocity ``v_mps`` latent with the known
  kinematics dq/dt = v. The fit is restricted to the axis's physical structure (:data:`EMPS_SUPPORT`):
  Janot et al. 2019's model, dv/dt = a + b·vir − c·v − d·sign(v) (:data:`EMPS_SUPPORT_JANOT`), with two
  friction terms more (:data:`EMPS_FEATURES`): a viscous friction that depends on the direction of motion,
  e·|v| (c ± e on either side), and a Stribeck term, f·sign(v)·exp(−(v/vs)²), the extra friction of slow
  motion (:func:`emps_stribeck`, vs = :data:`EMPS_STRIBECK_MPS`); sign(v) and |v| are smoothed below
  1 mm/s. The structure and vs were chosen on the validation block of the training record
  (``benchmarks/bench_real.py``, ``benchmarks/emps_friction_grid.py``). The coefficients are not signed:
  on the validation block the signed fit of Janot's structure chose the same model as the unsigned one, in
  more time.
"""

from __future__ import annotations

from sindyc_ev.errors import SystemDefinitionError
from sindyc_ev.identification.features import ExpressionFeature
from sindyc_ev.system import FitHints, ProductFeature, System

__all__ = [
    "tanks",
    "emps",
    "TANK_FEATURES",
    "TANK_SPILL",
    "TANK_SUPPORT",
    "TANK_SUPPORT_TORRICELLI",
    "TANK_SIGNS",
    "EMPS_FEATURES",
    "EMPS_SUPPORT",
    "EMPS_SUPPORT_JANOT",
    "EMPS_STRIBECK_MPS",
    "emps_stribeck",
    "TANK_LEVEL_BOUNDS_V",
    "tank_spill",
]

#: The tanks' levels in sensor volts: empty at 0 V, overflowing at 10 V.
TANK_LEVEL_BOUNDS_V = (0.0, 10.0)

#: Torricelli's outflow ~ sqrt(level) (smoothed below 0.1 V), for libraries with the system's features.
TANK_FEATURES = tuple(
    ProductFeature(f"sqrt({h})", (), uncentred=(h,), smooth=((h, 0.5, 0.1),)) for h in ("h1_v", "h2_v")
)


def tank_spill(level_v: float = 9.5, width_v: float = 0.25) -> ExpressionFeature:
    """The upper tank's overflow: the inflow ``u_v`` gated by a sigmoid of ``h1_v`` that opens at
    ``level_v`` over ``width_v``, 0.5·(1 + tanh((h1 − level)/width))·u (named ``spill``)."""
    return ExpressionFeature(f"u_v*0.5*(1 + tanh((h1_v - {level_v:g})/{width_v:g}))", name="spill")


#: The upper tank's overflow at the level and width the validation block chose.
TANK_SPILL = tank_spill()

#: The cascade with Torricelli's outflows (the terms each equation may use; ``1`` is the sensor's offset).
TANK_SUPPORT_TORRICELLI = {
    "h1_v": ("u_v", "sqrt(h1_v)", "spill"),
    "h2_v": ("1", "sqrt(h1_v)", "sqrt(h2_v)", "spill"),
}
#: The physical structure of the cascade the system declares: the lower tank's outflow a two-term orifice law
#: (a·√h2 + b·h2), the upper tank's Torricelli's; chosen on the validation block among
#: ``benchmarks/bench_real.py``'s ``TANK_STRUCTURES`` (free-run NRMSE 3.81 % against 4.88 % for Torricelli's
#: outflows and 4.66 % with the upper tank's outflow two-term instead).
TANK_SUPPORT = {"h1_v": TANK_SUPPORT_TORRICELLI["h1_v"], "h2_v": (*TANK_SUPPORT_TORRICELLI["h2_v"], "h2_v")}
#: The signs the physics gives the cascade's flows: the pump fills the upper tank, which drains (Torricelli's
#: outflow) into the lower one, which drains too; the upper tank's spill leaves it and partly reaches the lower
#: one. The lower tank's linear term (the orifice law's second term) and the sensor's offset are left free.
#: Chosen on the validation block: the fit from each of four starts converges to the same model (free-run NRMSE
#: 3.60 %), where unsigned only one of four starts reached 3.81 % (``benchmarks/bench_real.py``).
TANK_SIGNS = {
    "h1_v": {"u_v": 1, "sqrt(h1_v)": -1, "spill": -1},
    "h2_v": {"sqrt(h1_v)": 1, "sqrt(h2_v)": -1, "spill": 1},
}

#: Janot et al. 2019's model of the axis: M dv/dt = gτ·vir − Fv·v − Fc·sign(v) − offset.
EMPS_SUPPORT_JANOT = {"v_mps": ("1", "vir_v", "v_mps", "sign(v_mps)")}
#: The Stribeck velocity the validation block chose (``benchmarks/emps_friction_grid.py``: 5, 10, 20, 30 and
#: 50 mm/s gave a free-run NRMSE of 0.485, 0.464, 0.469, 0.499 and 0.56 %).
EMPS_STRIBECK_MPS = 0.01


def emps_stribeck(velocity_mps: float = EMPS_STRIBECK_MPS) -> ExpressionFeature:
    """The Stribeck term sign(v)·exp(−(v/vs)²) (sign smoothed below 1 mm/s, named ``stribeck(v_mps)``): the
    friction in excess of Coulomb's at speeds below ``velocity_mps``."""
    if not velocity_mps > 0:
        raise SystemDefinitionError(f"emps_stribeck: velocity_mps must be a positive speed, got {velocity_mps!r}")
    return ExpressionFeature(
        f"v_mps/sqrt(v_mps*v_mps + 1e-06)*exp(-(v_mps*v_mps)/{velocity_mps**2:g})", name="stribeck(v_mps)"
    )


#: The axis's friction features: Coulomb's sign(v) and the direction-dependent viscous |v|, both smoothed below
#: 1 mm/s (v (v² + w²)^(-1/2) and (v² + w²)^(1/2)), and the Stribeck term (:func:`emps_stribeck`).
EMPS_FEATURES = (
    ProductFeature("sign(v_mps)", (("v_mps", 1),), uncentred=("v_mps",), smooth=(("v_mps", -1.0, 1e-3),)),
    ProductFeature("abs(v_mps)", (), uncentred=("v_mps",), smooth=(("v_mps", 1.0, 1e-3),)),
    emps_stribeck(),
)
#: The physical structure the system declares: Janot's model with the direction-dependent viscous friction and
#: the Stribeck term, chosen on the validation block among ``benchmarks/bench_real.py``'s ``EMPS_STRUCTURES``
#: (free-run NRMSE 0.46 % against 1.03 % for Janot's model and 0.53 % with |v| alone).
EMPS_SUPPORT = {"v_mps": (*EMPS_SUPPORT_JANOT["v_mps"], "abs(v_mps)", "stribeck(v_mps)")}

tanks = System(
    "cascaded_tanks",
    states=[("h1_v", "V"), ("h2_v", "V")],
    inputs=[("u_v", "V")],
    rhs=None,
    input_bounds={"u_v": (0.0, 10.0)},
    enforced_bounds={"h1_v": TANK_LEVEL_BOUNDS_V, "h2_v": TANK_LEVEL_BOUNDS_V},
    fit_hints=FitHints(product_features=(*TANK_FEATURES, TANK_SPILL), support=TANK_SUPPORT, signs=TANK_SIGNS),
    description="Cascaded Tanks: upper level h1 latent, lower level h2 measured (sensor volts); both overflow at 10 V",
)

emps = System(
    "emps",
    states=[("qm_m", "m"), ("v_mps", "m/s")],
    inputs=[("vir_v", "V")],
    rhs=None,
    kinematics={"qm_m": "v_mps"},
    fit_hints=FitHints(product_features=EMPS_FEATURES, support=EMPS_SUPPORT),
    description="EMPS: position measured, velocity latent (dq/dt = v known)",
)
