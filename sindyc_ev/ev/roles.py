"""The vehicle protocol: which signals of a system play the roles of a vehicle.

The EV application (drive cycles, the full-trip planner, the economic MPC cost,
the exact-cycle baseline, energy metrics) works on any system that declares
these roles (``System(..., roles={...})``) and an energy function
(``battery_energy_wh``): the thesis's three EV models do, and so can a user's
own vehicle model. :class:`VehicleSignals` resolves the roles to positions
once, with one clear error when a system is not a vehicle.

=================  =========================================  ==========
role               signal                                     required
=================  =========================================  ==========
``position``       distance travelled, m                      yes
``speed``          speed, m/s                                 yes
``soc``            state of charge, %                         yes
``traction``       traction force input, N                    yes
``brake``          friction brake force input, N              yes
``temperature``    battery temperature, °C                    no
``cooling``        cooling power input, W                     no
=================  =========================================  ==========

Examples
--------
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.ev.roles import VehicleSignals
>>> sig = VehicleSignals.of(make_model("thermal"))
>>> sig.speed, sig.soc, sig.traction, sig.cooling
(1, 2, 0, 2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import SystemDefinitionError

__all__ = ["VehicleSignals", "VEHICLE_ROLES", "battery_energy_wh", "wh_per_soc_pct"]

#: Roles a vehicle must declare (states: position, speed, soc; inputs: traction, brake).
VEHICLE_ROLES = ("position", "speed", "soc", "traction", "brake")


@dataclass(frozen=True)
class VehicleSignals:
    """Positions of a vehicle's signals in its state and input vectors.

    Attributes
    ----------
    position, speed, soc : int
        State positions.
    temperature : int or None
        State position of the battery temperature, if modelled.
    traction, brake : int
        Input positions.
    cooling : int or None
        Input position of the cooling power, if any.
    names : dict
        Role → signal name.
    """

    position: int
    speed: int
    soc: int
    traction: int
    brake: int
    temperature: int | None
    cooling: int | None
    names: dict

    @classmethod
    def of(cls, system) -> VehicleSignals:
        """Resolve ``system``'s roles; raise if it is not a vehicle."""
        roles = getattr(system, "roles", {}) or {}
        missing = [r for r in VEHICLE_ROLES if r not in roles]
        if missing:
            raise SystemDefinitionError(
                f"{getattr(system, 'name', system)!r} is not a vehicle: it declares no {missing} role(s). "
                "Drive cycles, plans and the economic MPC need states for position, speed and SOC and "
                "inputs for traction and brake (System(..., roles={'position': ..., 'speed': ..., "
                "'soc': ..., 'traction': ..., 'brake': ...})); for other systems use "
                "`sindyc-ev track` (tracking MPC)"
            )
        st, inp = system.states, system.inputs

        def state(role):
            return st.index(roles[role]) if role in roles else None

        def inp_(role):
            return inp.index(roles[role]) if role in roles else None

        return cls(
            state("position"),
            state("speed"),
            state("soc"),
            inp_("traction"),
            inp_("brake"),
            state("temperature"),
            inp_("cooling"),
            {r: roles[r] for r in roles},
        )

    @property
    def has_temperature(self) -> bool:
        return self.temperature is not None


def battery_energy_wh(model, states) -> float:
    """Energy drawn from the battery along ``states`` (Wh; negative: charged), by the vehicle's own definition.

    A vehicle model defines it (``model.battery_energy_wh(states)``, the EV models':
    :meth:`~sindyc_ev.ev.models.EVModel.battery_energy_wh`); a learned model of a vehicle (a
    SINDyC surrogate, a baseline) has the energy of the system it was identified from
    (``model.true_model()``), so a plan on a surrogate reports the same energy definition.
    """
    own = getattr(model, "battery_energy_wh", None)
    if callable(own):
        return own(states)
    true_model = getattr(model, "true_model", None)
    if callable(true_model):
        return battery_energy_wh(true_model(), states)
    raise SystemDefinitionError(
        f"{getattr(model, 'name', model)!r} defines no battery energy: a vehicle model "
        "needs battery_energy_wh(states), a learned model true_model()"
    )


def wh_per_soc_pct(model, x_ref) -> float:
    """Battery energy of one SOC percentage point at state ``x_ref``, from :func:`battery_energy_wh`.

    Uses only the vehicle's own energy definition, so it holds for surrogates too
    (exact for a constant capacity; at ``x_ref``'s temperature otherwise).
    """
    x_ref = np.asarray(x_ref, dtype=float)
    pair = np.vstack([x_ref, x_ref])
    isoc = VehicleSignals.of(model).soc
    pair[0, isoc], pair[1, isoc] = 1.0, 0.0
    return float(battery_energy_wh(model, pair))
