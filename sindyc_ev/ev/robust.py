"""Tube-style constraint tightening from the identified one-step error of a prediction model.

The EV's tube: the error bound over a plant-parameter box and the speed feedback are the vehicle's; the
prediction step, its Jacobians and the propagation along the horizon are the toolkit's
(:func:`~sindyc_ev.control.tube.prediction_step`, :func:`~sindyc_ev.control.tube.step_jacobians`,
:func:`~sindyc_ev.control.tube.propagate_margins`, which also serve the generic tube on a tracking cost).

Three steps (see ``docs/robustness.md`` for what the result guarantees and what not):

1. :func:`one_step_error_bound` — a per-state bound ``w`` on the one-step
   prediction error ``|x_{k+1} − F̂(x_k, u_k)|`` of the controller's prediction
   model ``F̂`` (the RK4 step the LTV controller linearises), measured on
   validation data: against the data themselves and against the plant at every
   corner of a parameter-uncertainty box (mass, C_d, R_batt, regen efficiency),
   evaluated on the same state–input pairs.
2. :func:`tube_margins` — the bound is propagated along the horizon through the
   element-wise absolute value of the linearised error dynamics under a virtual
   speed feedback ``K`` (Chisci et al. 2001; the rigid tube of Mayne et al. 2005):
   ``e_1 = |A| n̄ + w``, ``e_{k+1} = M e_k + w`` with ``M = max |A + B K|``
   over the validation points, ``n̄`` a bound on the measurement error.
3. :class:`TubeLTVMPC` (``ltv-robust``) — :class:`~sindyc_ev.control.qp.ltv.LTVMPC`
   with those margins in the economic cost's :class:`~sindyc_ev.ev.economic.EconomicSettings`
   (``band_margin_mps``, ``soc_margin_pct``, ``temp_margin_c``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from sindyc_ev.control.qp.ltv import LTVMPC
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.control.tube import prediction_step, propagate_margins, step_jacobians
from sindyc_ev.errors import ParameterError
from sindyc_ev.ev.economic import EconomicSettings
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.params import EVParams
from sindyc_ev.ev.roles import VehicleSignals
from sindyc_ev.system import rk4

__all__ = [
    "ParameterBox",
    "ErrorBound",
    "TubeSettings",
    "one_step_error_bound",
    "parameter_corners",
    "perturbed_params",
    "tube_margins",
    "robust_settings",
    "tubes_for",
    "TubeLTVMPC",
]


@dataclass(frozen=True)
class ParameterBox:
    """Relative (or absolute) plant-parameter mismatch against the controller's model.

    Parameters
    ----------
    mass_rel : float, default=0.10
        Vehicle mass within ±``mass_rel`` of nominal.
    drag_rel : float, default=0.10
        Drag coefficient C_d within ±``drag_rel``.
    resistance_rel : float, default=0.20
        Battery resistance R_batt within ±``resistance_rel`` (constant-R models; for
        ``thermal-rbatt`` the Table-2 regression is scaled by the same factor).
    regen_abs : float, default=0.05
        Regeneration efficiency within ±``regen_abs`` (absolute), clipped to (0, 1].
    """

    mass_rel: float = 0.10
    drag_rel: float = 0.10
    resistance_rel: float = 0.20
    regen_abs: float = 0.05

    def __post_init__(self) -> None:
        for name in ("mass_rel", "drag_rel", "resistance_rel", "regen_abs"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v < 1):
                raise ParameterError(f"{name} must be in [0, 1), got {v!r}")


def perturbed_params(
    params: EVParams,
    *,
    mass_factor: float = 1.0,
    drag_factor: float = 1.0,
    resistance_factor: float = 1.0,
    regen_delta: float = 0.0,
    ambient_temp_c: float | None = None,
) -> EVParams:
    """``params`` with mass, C_d, R_batt scaled, regen efficiency shifted and T_amb set."""
    veh = replace(
        params.vehicle,
        mass_kg=params.vehicle.mass_kg * mass_factor,
        drag_coeff=params.vehicle.drag_coeff * drag_factor,
        coastdown_c_n_per_mps2=params.vehicle.coastdown_c_n_per_mps2 * drag_factor,
        regen_efficiency=float(np.clip(params.vehicle.regen_efficiency + regen_delta, 1e-3, 1.0)),
    )
    bat = replace(params.battery, resistance_ohm=params.battery.resistance_ohm * resistance_factor)
    rb = params.rbatt
    rb = replace(
        rb,
        intercept_mohm=rb.intercept_mohm * resistance_factor,
        soc_mohm_per_pct=rb.soc_mohm_per_pct * resistance_factor,
        soc2_mohm_per_pct2=rb.soc2_mohm_per_pct2 * resistance_factor,
        temp_mohm_per_k=rb.temp_mohm_per_k * resistance_factor,
        temp2_mohm_per_k2=rb.temp2_mohm_per_k2 * resistance_factor,
    )
    th = params.thermal if ambient_temp_c is None else replace(params.thermal, ambient_temp_c=float(ambient_temp_c))
    return params.replace(vehicle=veh, battery=bat, rbatt=rb, thermal=th)


def parameter_corners(params: EVParams, box: ParameterBox) -> list[EVParams]:
    """The nominal parameters and the 2⁴ corners of ``box`` around them."""
    out = [params]
    for sm, sd, sr, se in itertools.product((-1, 1), repeat=4):
        out.append(
            perturbed_params(
                params,
                mass_factor=1 + sm * box.mass_rel,
                drag_factor=1 + sd * box.drag_rel,
                resistance_factor=1 + sr * box.resistance_rel,
                regen_delta=se * box.regen_abs,
            )
        )
    return out


@dataclass(frozen=True)
class ErrorBound:
    """Per-state bound on the one-step prediction error of a model.

    Attributes
    ----------
    state_names : tuple of str
    one_step : tuple of float
        ``w_i``: the ``quantile`` of ``|x_{k+1} − F̂(x_k, u_k)|_i`` over all samples and
        parameter corners, in the state's unit per controller step.
    quantile : float
        1.0 is the maximum.
    n_samples : int
        State–input pairs used (per parameter corner).
    n_corners : int
        Plants the residuals were taken against (nominal + corners of the box).
    max_force_n : float
        Input envelope of the samples (inf: all samples).
    dt_s : float
    per_corner_max : tuple of tuple of float
        Maximum |error| per plant (rows) and state (columns), for the report.
    """

    state_names: tuple
    one_step: tuple
    quantile: float
    n_samples: int
    n_corners: int
    dt_s: float
    max_force_n: float = math.inf
    per_corner_max: tuple = ()

    def as_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "state_names": list(self.state_names),
            "one_step": dict(zip(self.state_names, map(float, self.one_step))),
            "quantile": self.quantile,
            "n_samples": self.n_samples,
            "n_corners": self.n_corners,
            "dt_s": self.dt_s,
            "max_force_n": None if math.isinf(self.max_force_n) else self.max_force_n,
            "per_corner_max": [dict(zip(self.state_names, map(float, r))) for r in self.per_corner_max],
        }


def _pairs(trajectories, sig: VehicleSignals, min_speed_mps: float, max_force_n: float = np.inf):
    xs, us, xn = [], [], []
    for tr in trajectories:
        x, u = np.asarray(tr.states, float), np.asarray(tr.inputs, float)
        xs.append(x[:-1])
        us.append(u[:-1])
        xn.append(x[1:])
    x, u, xn = np.vstack(xs), np.vstack(us), np.vstack(xn)
    forces = [sig.traction, sig.brake]
    keep = (
        np.all(np.isfinite(x), axis=1)
        & np.all(np.isfinite(xn), axis=1)
        & (x[:, sig.speed] >= min_speed_mps)
        & np.all(np.abs(u[:, forces]) <= max_force_n, axis=1)
    )
    return x[keep], u[keep], xn[keep]


def one_step_error_bound(
    model,
    trajectories,
    *,
    plant_name: str | None = None,
    params: EVParams | None = None,
    box: ParameterBox | None = None,
    quantile: float = 1.0,
    dt_s: float = 1.0,
    substeps: int = 4,
    plant_substeps: int = 10,
    min_speed_mps: float = 0.0,
    max_force_n: float = math.inf,
) -> ErrorBound:
    """Bound the one-step prediction error of ``model`` on validation ``trajectories``.

    Parameters
    ----------
    model : EVModel or Surrogate
        The controller's prediction model (its ``casadi_rhs``, stepped by RK4 as in LTV-MPC).
    trajectories : list of Trajectory
        Validation data (full states, e.g. ``dataset.trajectories("validation")``).
    plant_name : str, optional
        True model to evaluate the parameter corners on (default: the surrogate's
        ``model_name`` or ``model.name``).
    params : EVParams, optional
        Nominal plant parameters (default: ``model.params``).
    box : ParameterBox, optional
        Parameter mismatch to cover; ``None``: only the data's own residuals.
    quantile : float, default=1.0
        Quantile of |error| per state (1.0: the maximum).
    dt_s : float, default=1.0
    substeps : int, default=4
        RK4 sub-steps of the prediction (LTV-MPC's ``rk4_substeps``).
    plant_substeps : int, default=10
        RK4 sub-steps of the plant corners (the closed loop's).
    min_speed_mps : float, default=0.0
        Samples below this speed are left out.
    max_force_n : float, default=inf
        Only samples with traction and brake forces up to this are used: the bound
        holds on that input envelope, which the tightened controller enforces by
        using the same value as its ``EconomicSettings.max_force_n`` (see
        :func:`robust_settings`). Mismatch in mass grows with the force, so the
        envelope keeps the bound (and the margins) at the size of the driving regime.
    """
    if not 0 < quantile <= 1:
        raise ParameterError(f"quantile must be in (0, 1], got {quantile}")
    sig = VehicleSignals.of(model)
    x, u, x_next = _pairs(trajectories, sig, min_speed_mps, max_force_n)
    if x.shape[0] == 0:
        raise ParameterError("no state-input pairs in the trajectories")
    pred = prediction_step(model, dt_s, substeps).map(x.shape[0])
    x_hat = np.asarray(pred(x.T, u.T)).T
    x_hat[:, sig.speed] = np.maximum(x_hat[:, sig.speed], 0.0)  # the controller's band sees v ≥ 0
    targets = [x_next]
    if box is not None:
        nominal = params if params is not None else model.params
        name = plant_name or getattr(model, "model_name", None) or model.name
        for p in parameter_corners(nominal, box):
            plant = make_model(name, p)
            targets.append(rk4(plant.rhs, x, u, dt_s / plant_substeps, plant_substeps))
    errs = np.abs(np.stack(targets) - x_hat[None])  # (n_targets, n, nx)
    per_corner = errs.max(axis=1)
    w = np.quantile(errs.reshape(-1, x.shape[1]), quantile, axis=0)
    return ErrorBound(
        tuple(model.state_names),
        tuple(float(v) for v in w),
        float(quantile),
        int(x.shape[0]),
        len(targets),
        float(dt_s),
        float(max_force_n),
        tuple(tuple(float(v) for v in r) for r in per_corner),
    )


@dataclass(frozen=True)
class TubeSettings:
    """How the one-step bound becomes per-stage margins.

    Parameters
    ----------
    speed_contraction : float, default=0.5
        ρ: the virtual feedback ``K`` on the traction force puts the linearised speed
        error dynamics at ``e_v+ = ρ e_v`` at the median validation point (1.0 with
        ``K = 0``: the open-loop prediction error, ``e_k ≈ k w``).
    noise_bound : dict, default={}
        Bound n̄ on |measurement error| per state name (e.g. 3σ of Gaussian noise).
    road_uncertainty_mps : float, default=0.0
        Added to every speed margin when the controller does not see the road it is
        checked against (e.g. it is given the nominal cycle while traffic deviates by
        up to this much). 0 when the controller sees the current road (the default here).
    n_linearisation_points : int, default=400
        Validation points at which |A + B K| is evaluated (evenly spaced samples).
    max_band_margin_mps : float, default=1.5
        Cap of the speed margin per stage (the band's half-width; beyond it the band closes).
    max_soc_margin_pct, max_temp_margin_c : float, default=2.0, 2.0
        Caps of the SOC and temperature margins. SOC and T are integrators the controller
        does not steer back, so their propagated bounds grow about linearly with the stage;
        they tighten *hard* state bounds of the QP, and uncapped (e.g. with a poor thermal
        surrogate: 0.46 °C per step, 9 °C at stage 20) they close the temperature window
        and make every step infeasible. Beyond the cap the margin no longer bounds the error.
    """

    speed_contraction: float = 0.5
    noise_bound: dict = field(default_factory=dict)
    road_uncertainty_mps: float = 0.0
    n_linearisation_points: int = 400
    max_band_margin_mps: float = 1.5
    max_soc_margin_pct: float = 2.0
    max_temp_margin_c: float = 2.0

    def __post_init__(self) -> None:
        if not (isinstance(self.speed_contraction, (int, float)) and 0 <= self.speed_contraction <= 1):
            raise ParameterError(f"speed_contraction must be in [0, 1], got {self.speed_contraction!r}")
        if not isinstance(self.noise_bound, dict) or not all(
            isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in self.noise_bound.values()
        ):
            raise ParameterError(f"noise_bound must map state names to numbers >= 0, got {self.noise_bound!r}")
        for name in ("road_uncertainty_mps", "max_band_margin_mps", "max_soc_margin_pct", "max_temp_margin_c"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be >= 0, got {v!r}")
        if (
            isinstance(self.n_linearisation_points, bool)
            or not isinstance(self.n_linearisation_points, int)
            or self.n_linearisation_points < 1
        ):
            raise ParameterError(
                f"n_linearisation_points must be a positive integer, got {self.n_linearisation_points!r}"
            )


def _error_dynamics(model, trajectories, settings: TubeSettings, dt_s: float, substeps: int, max_force_n: float):
    """(|A| max, |A + B K| max) over validation points, and the gain K on the traction force."""
    sig = VehicleSignals.of(model)
    x, u, _ = _pairs(trajectories, sig, 0.5, max_force_n)
    idx = np.linspace(0, x.shape[0] - 1, min(settings.n_linearisation_points, x.shape[0])).astype(int)
    a, b = step_jacobians(model, dt_s, substeps, x[idx], u[idx])
    iv, ia = sig.speed, sig.traction
    a_vv, b_va = float(np.median(a[:, iv, iv])), float(np.median(b[:, iv, ia]))
    k_gain = (settings.speed_contraction - a_vv) / b_va if abs(b_va) > 1e-12 else 0.0
    kmat = np.zeros((b.shape[2], a.shape[1]))
    kmat[ia, iv] = k_gain
    a_cl = a + np.einsum("kij,jl->kil", b, kmat)
    return np.abs(a).max(axis=0), np.abs(a_cl).max(axis=0), k_gain


def tube_margins(
    bound: ErrorBound,
    horizon_steps: int,
    *,
    model=None,
    trajectories=None,
    settings: TubeSettings | None = None,
    dt_s: float = 1.0,
    substeps: int = 4,
) -> dict:
    """Per-stage margins (stages 1 … H) from a one-step bound.

    ``e_1 = |A| n̄ + w`` and ``e_{k+1} = M e_k + w`` with ``M = max |A + B K|`` over the
    validation points (see :class:`TubeSettings`); without ``model``/``trajectories``
    ``M`` is the identity on every state (``e_k = n̄ + k w``, the accumulating sum).
    The margins are capped (:class:`TubeSettings` ``max_*``); ``stage_bounds`` are not.

    Returns
    -------
    dict
        ``band_margin_mps``, ``soc_margin_pct``, ``temp_margin_c`` (tuples of length H,
        ready for :class:`EconomicSettings`), ``stage_bounds`` (H × n_states list),
        ``feedback_gain_n_per_mps`` and ``contraction_matrix``.
    """
    s = settings or TubeSettings()
    names = list(bound.state_names)
    unknown = set(s.noise_bound) - set(names)
    if unknown:
        raise ParameterError(f"noise_bound names unknown state(s) {sorted(unknown)}; states: {names}")
    w = np.asarray(bound.one_step, dtype=float)
    nbar = np.array([s.noise_bound.get(n, 0.0) for n in names])
    if model is not None and trajectories is not None:
        a_abs, m, k_gain = _error_dynamics(model, trajectories, s, dt_s, substeps, bound.max_force_n)
    else:
        a_abs, m, k_gain = np.eye(len(names)), np.eye(len(names)), 0.0
    stages = propagate_margins(w, horizon_steps, m, first=a_abs @ nbar + w)
    roles = getattr(model, "roles", None) or {"speed": "v_mps", "soc": "soc_pct", "temperature": "temp_c"}
    iv = names.index(roles["speed"])
    band = np.minimum(stages[:, iv] + s.road_uncertainty_mps, s.max_band_margin_mps)
    soc = np.minimum(stages[:, names.index(roles["soc"])], s.max_soc_margin_pct)
    temp = (
        np.minimum(stages[:, names.index(roles["temperature"])], s.max_temp_margin_c)
        if roles.get("temperature") in names
        else ()
    )
    out = {
        "band_margin_mps": tuple(float(v) for v in band),
        "soc_margin_pct": tuple(float(v) for v in soc),
        "temp_margin_c": tuple(float(v) for v in temp),
        "stage_bounds": stages.tolist(),
        "feedback_gain_n_per_mps": float(k_gain),
        "contraction_matrix": m.tolist(),
        "state_names": names,
    }
    return out


def robust_settings(base: EconomicSettings, margins: dict, bound: ErrorBound | None = None) -> EconomicSettings:
    """``base`` with the margins of :func:`tube_margins`.

    With ``bound``, the force limit becomes ``min(base.max_force_n, bound.max_force_n)``: the
    controller stays inside the input envelope on which the error bound was measured.
    """
    temp = margins.get("temp_margin_c", ())
    force = base.max_force_n if bound is None else min(base.max_force_n, bound.max_force_n)
    return replace(
        base,
        band_margin_mps=tuple(margins["band_margin_mps"]),
        soc_margin_pct=tuple(margins["soc_margin_pct"]),
        temp_margin_c=tuple(temp),
        max_force_n=float(force),
    )


def tubes_for(
    model,
    validation,
    base: MPCSettings,
    economic: EconomicSettings | None = None,
    *,
    box: ParameterBox | None = None,
    noise_std: dict | None = None,
    force_envelope_n: float = 6000.0,
    tube_settings: TubeSettings | None = None,
) -> tuple[EconomicSettings, dict]:
    """The tightened economic settings of ``ltv-robust`` (``economic`` with the margins) for
    prediction ``model`` from ``validation`` data, on the horizon and step of ``base``.

    The one-step error bound over the parameter ``box`` (default :class:`ParameterBox`) on the
    input envelope ``force_envelope_n``, propagated into per-stage margins with the noise bound
    3σ of ``noise_std``. Returns ``(settings, info)``; ``info`` is JSON-ready provenance.
    """
    box = ParameterBox() if box is None else box
    tube = tube_settings or TubeSettings(noise_bound={k: 3.0 * v for k, v in (noise_std or {}).items()})
    bound = one_step_error_bound(model, validation, box=box, max_force_n=force_envelope_n, dt_s=base.dt_s)
    margins = tube_margins(
        bound, base.horizon_steps, model=model, trajectories=validation, settings=tube, dt_s=base.dt_s
    )
    settings = robust_settings(economic or EconomicSettings(), margins, bound)
    info = {
        "error_bound": bound.as_dict(),
        "tube_settings": asdict(tube),
        "margins": {
            k: margins[k] for k in ("band_margin_mps", "soc_margin_pct", "temp_margin_c", "feedback_gain_n_per_mps")
        },
        "max_force_n": settings.max_force_n,
    }
    return settings, info


class TubeLTVMPC(LTVMPC):
    """LTV-MPC with tube margins (``ltv-robust``): :class:`LTVMPC` on an economic cost whose
    settings carry the margins (:func:`tubes_for`); on a tracking cost, :class:`LTVMPC` on the
    toolkit's :class:`~sindyc_ev.control.tube.TubeTrackingCost` (:func:`~sindyc_ev.control.tube.with_tube`).

    (Where the road band's lower edge is the physical floor ``v = 0`` it is not tightened;
    :func:`sindyc_ev.ev.windows.horizon_data` applies that rule for every controller.)
    """

    name = "ltv-robust"

    def __init__(self, model, cost, settings: MPCSettings | None = None, *, rk4_substeps: int = 4):
        # on the EV economic cost the margins are already in its settings (tubes_for): unchanged; on
        # a tracking cost the toolkit's generic tube tightens its state limits
        from sindyc_ev.control.tube import TubeSettings, tracking_cost_of, with_tube

        if tracking_cost_of(cost) is not None:
            cost = with_tube(model, cost, TubeSettings(substeps=rk4_substeps))
        super().__init__(model, cost, settings, rk4_substeps=rk4_substeps)
