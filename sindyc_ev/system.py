"""The system protocol: any controlled ODE, with named, unit-bearing states and inputs.

A :class:`System` is written once — a right-hand side ``rhs(x, u, p)`` that
works on numpy arrays (vectorised over samples) and on CasADi symbols — and
everything else is derived from it: the vectorised numeric ``rhs``, the CasADi
function ``casadi_rhs``, RK4 steps (numpy and compiled CasADi), exact Jacobians
by automatic differentiation. Simulators, identification, planners and
controllers take any object with this protocol (:class:`BaseSystem`): a
``System``, a fitted SINDyC :class:`~sindyc_ev.identification.surrogate.Surrogate`,
or a baseline model.

Beyond the equations a system declares what a toolkit needs to use it well:
bounds on states and inputs (excitation stays inside them, controllers respect
them), *known physics* that identification need not learn (a kinematic state
such as ``ds/dt = v``; states the dynamics do not depend on), bounds the plant
enforces by itself (the vehicle stops instead of reversing: ``v ≥ 0``),
typical magnitudes for solver scaling, and application roles (which state is
the vehicle's speed). States are reached by name through a :class:`Layout`
(``system.states.v_mps`` is the speed's position), never by position outside
the system that defines the order.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev import System
>>> from sindyc_ev import smath as sm
>>> def rhs(x, u, p):
...     return [x[1], -p["k"] * x[0] - p["c"] * x[1] - p["a"] * x[0] ** 3 + u[0]]
>>> duffing = System("duffing", states=[("x_m", "m"), ("v_mps", "m/s")], inputs=[("f_n", "N")],
...                  rhs=rhs, params={"k": 1.0, "c": 0.2, "a": 0.5},
...                  input_bounds={"f_n": (-2.0, 2.0)}, state_bounds={"x_m": (-3.0, 3.0)},
...                  x0=[0.0, 0.0])
>>> duffing.states.v_mps
1
>>> duffing.rhs(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([[0.0], [1.0]])).tolist()
[[0.0, -1.5], [1.0, 0.8]]
>>> xn = duffing.step(np.array([1.0, 0.0]), np.array([0.0]), dt_s=0.1)
>>> bool(np.allclose(xn, np.asarray(duffing.casadi_stepper(0.1)(np.array([1.0, 0.0]), 0.0)).ravel()))
True
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from sindyc_ev.errors import DataError, SindycEvError, SystemDefinitionError, UsageError

__all__ = ["Layout", "BaseSystem", "System", "Exclusion", "ProductFeature", "FitHints", "check_names", "rk4"]

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = ("t_s",)


def check_names(pairs, what: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Validate ``[(name, unit), ...]`` (or plain names); return (names, units)."""
    if isinstance(pairs, (str, bytes)) or not isinstance(pairs, Sequence) or not pairs:
        raise SystemDefinitionError(
            f"{what} must be a non-empty list of (name, unit) pairs, "
            f"e.g. [('x_m', 'm'), ('v_mps', 'm/s')]; got {pairs!r}"
        )
    names, units = [], []
    for item in pairs:
        if isinstance(item, str):
            name, unit = item, ""
        elif isinstance(item, Sequence) and len(item) == 2 and all(isinstance(s, str) for s in item):
            name, unit = item
        else:
            raise SystemDefinitionError(f"each of the {what} must be a (name, unit) pair of strings, got {item!r}")
        if not _NAME.match(name) or name in _RESERVED:
            raise SystemDefinitionError(
                f"{what[:-1]} name {name!r} must be an identifier (letters, digits, '_', not starting "
                f"with a digit) other than {', '.join(_RESERVED)}; it becomes a CSV column"
            )
        names.append(name)
        units.append(unit)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SystemDefinitionError(f"{what} names must be unique, {dup} repeated")
    return tuple(names), tuple(units)


class Layout:
    """Names of a signal vector and their positions.

    ``layout.v_mps`` and ``layout["v_mps"]`` are the position of ``v_mps``;
    :meth:`resolve` also accepts a unique stem (``"v"`` for ``v_mps``).

    Parameters
    ----------
    names : sequence of str
    units : sequence of str, optional

    Examples
    --------
    >>> from sindyc_ev.system import Layout
    >>> lay = Layout(["s_m", "v_mps", "soc_pct"], ["m", "m/s", "%"])
    >>> lay.v_mps, lay["soc_pct"], lay.resolve("v"), lay.unit("s_m")
    (1, 2, 'v_mps', 'm')
    """

    __slots__ = ("names", "units", "_index")

    def __init__(self, names, units=None):
        self.names = tuple(names)
        self.units = tuple(units) if units is not None else ("",) * len(self.names)
        self._index = {n: i for i, n in enumerate(self.names)}

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def __contains__(self, name) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> int:
        return self.index(name)

    def __getattr__(self, name: str) -> int:
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self._index[name]
        except KeyError:
            raise AttributeError(f"no signal {name!r}; signals are {', '.join(self.names)}") from None

    def __eq__(self, other) -> bool:
        return isinstance(other, Layout) and self.names == other.names

    def __hash__(self) -> int:
        return hash(self.names)

    def __repr__(self) -> str:
        return f"Layout({list(self.names)})"

    def index(self, name: str) -> int:
        """Position of ``name`` (exact name)."""
        try:
            return self._index[name]
        except KeyError:
            raise SystemDefinitionError(f"no signal {name!r}; signals are {', '.join(self.names)}") from None

    def indices(self, names) -> list[int]:
        """Positions of several names."""
        return [self.index(n) for n in names]

    def unit(self, name: str) -> str:
        """Unit of ``name``."""
        return self.units[self.index(name)]

    def matches(self, name: str) -> list[str]:
        """``[name]`` if it is a name here, else every name whose stem (before the unit suffix) it is."""
        if name in self._index:
            return [name]
        return [n for n in self.names if n.rsplit("_", 1)[0] == name]

    def resolve(self, name: str) -> str:
        """The full name for ``name``: itself, or the one name whose stem (before the unit suffix) it is."""
        hits = self.matches(name)
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise SystemDefinitionError(f"{name!r} is ambiguous among {hits}; give the full name")
        raise SystemDefinitionError(f"no signal {name!r}; signals are {', '.join(self.names)}")


@dataclass(frozen=True)
class Exclusion:
    """Sample pairs left out of the regression of some equations.

    Parameters
    ----------
    state : str
        State whose value selects the pairs.
    below : float
        Pairs with ``state`` below this at either end of the interval are left out.
    equations : tuple of str
        Learned states whose equations leave the pairs out (the others use every pair).

    Examples
    --------
    The EV's speed equation leaves out standstill pairs (its ``tanh(v / 0.5)``
    smoothing is no low-degree polynomial): ``Exclusion("v_mps", 2.0, ("v_mps",))``.
    """

    state: str
    below: float
    equations: tuple = ()

    def __post_init__(self) -> None:
        if not isinstance(self.state, str):
            raise SystemDefinitionError(f"Exclusion.state must be a state name, got {self.state!r}")
        if not (isinstance(self.below, (int, float)) and math.isfinite(self.below)):
            raise SystemDefinitionError(f"Exclusion.below must be a finite number, got {self.below!r}")
        if not isinstance(self.equations, tuple) or not all(isinstance(e, str) for e in self.equations):
            raise SystemDefinitionError(f"Exclusion.equations must be a tuple of state names, got {self.equations!r}")


@dataclass(frozen=True)
class ProductFeature:
    """A product of powers of variables, added to a polynomial library (``library="physics"``).

    Parameters
    ----------
    name : str
        Feature name, e.g. ``"(f_acc_n v_mps)^2"``.
    powers : tuple of (str, int)
        Variable and exponent of each integer-power factor.
    uncentred : tuple of str, default=()
        Variables that enter divided by their scale but not centred (a physical
        product such as ``F·v`` needs the speed itself, not its deviation).
    smooth : tuple of (str, float, float), default=()
        Smooth real-power factors ``(x² + w²)^(a/2)`` as (variable, exponent ``a``,
        width ``w`` in the variable's unit): ``|x|^a`` rounded off below ``w``, so
        differentiable at 0 — e.g. the convection law h ∝ v^0.89.

    Examples
    --------
    >>> f = ProductFeature("h(v_mps) temp_c", (("temp_c", 1),), uncentred=("v_mps",),
    ...                    smooth=(("v_mps", 0.89, 0.5),))
    >>> f.variables
    ('temp_c', 'v_mps')
    """

    name: str
    powers: tuple
    uncentred: tuple = ()
    smooth: tuple = ()

    def __post_init__(self) -> None:
        if not all(isinstance(v, str) and isinstance(p, int) and p > 0 for v, p in self.powers):
            raise SystemDefinitionError(
                f"ProductFeature {self.name!r}: powers must be (name, positive int) pairs, got {self.powers!r}"
            )
        if not all(len(t) == 3 and isinstance(t[0], str) and float(t[1]) != 0 and float(t[2]) > 0 for t in self.smooth):
            raise SystemDefinitionError(
                f"ProductFeature {self.name!r}: smooth must be (name, exponent != 0, "
                f"width > 0) triples, got {self.smooth!r}"
            )
        if not self.powers and not self.smooth:
            raise SystemDefinitionError(f"ProductFeature {self.name!r} has no factor")

    @property
    def variables(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys([v for v, _ in self.powers] + [t[0] for t in self.smooth]))


@dataclass(frozen=True)
class FitHints:
    """What a system tells identification beyond its equations.

    Parameters
    ----------
    exclusion : Exclusion or None, default=None
        Sample pairs left out of some equations' regression.
    product_features : tuple of ProductFeature, ExpressionFeature or str, default=()
        The extra features of the ``"physics"`` and ``"linear+features"`` libraries (and of a
        ``...+features`` spec): products the physics says matter (``ProductFeature``, e.g. the
        electrical power ``F·v`` squared), or expressions of named states and inputs
        (:class:`~sindyc_ev.identification.features.ExpressionFeature`: a text such as
        ``"sqrt(h1_v)"``, read as one when given as a plain string, or a function written with
        :mod:`sindyc_ev.smath`), exported and used by every controller in closed form.
    excitation_bounds : dict input -> (lower, upper), optional
        The range the designed excitation signals use, where an identification
        experiment must stay inside a smaller range than the actuator's (default:
        the input bounds). Lotka–Volterra is excited with ``u ≥ 0``, as in Kaiser
        et al. (2018): a negative input may remove predators that do not exist.
    optional_features : dict name -> tuple of ProductFeature, optional
        Further physics features a registered library may add on request
        (``physics-convection`` adds ``optional_features["convection"]``).
    support : dict state -> tuple of feature names, optional
        The structure the physics gives the simulation-error fit: the only terms each learned
        equation may use (e.g. Torricelli's ``u_v`` and ``sqrt(h1_v)`` for an upper tank). Used by
        :func:`~sindyc_ev.identification.simulation_error.identify_simulation` when the library holds
        every named term, else the whole library is used (and the report says so).
    signs : dict state -> dict feature -> +1 or -1, optional
        The sign the physics gives some terms' coefficients (e.g. an inflow ``u_v`` adds to the upper
        tank, ``+1``; its outflow ``sqrt(h1_v)`` drains it, ``-1``), kept by the simulation-error fit as
        bounds on those coefficients (its one-step start included), when the library holds every named
        term. A feature's scale is positive, so that is the sign of the physical term; the constant
        ``"1"`` also collects the centring of the linear terms and cannot be signed.
    """

    exclusion: Exclusion | None = None
    product_features: tuple = ()
    excitation_bounds: dict = field(default_factory=dict)
    optional_features: dict = field(default_factory=dict)
    support: dict = field(default_factory=dict)
    signs: dict = field(default_factory=dict)


def _bounds_dict(value, names, what: str, system: str) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    if value is None:
        return out
    if not isinstance(value, Mapping):
        raise SystemDefinitionError(f"{system}: {what} must be a dict name -> (lower, upper), got {value!r}")
    for name, pair in value.items():
        if name not in names:
            raise SystemDefinitionError(f"{system}: {what} names {name!r}, which is not one of {', '.join(names)}")
        try:
            lo, hi = pair
            lo = -math.inf if lo is None else float(lo)
            hi = math.inf if hi is None else float(hi)
        except (TypeError, ValueError):
            raise SystemDefinitionError(f"{system}: {what}[{name!r}] must be (lower, upper), got {pair!r}") from None
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise SystemDefinitionError(f"{system}: {what}[{name!r}] = ({lo}, {hi}) needs lower < upper")
        out[name] = (lo, hi)
    return out


class BaseSystem:
    """The protocol every model in sindyc-ev satisfies (a true system, a surrogate, a baseline).

    Subclasses set the metadata with :meth:`_init_metadata` and implement
    :meth:`_numeric` (numpy, vectorised over leading axes) and :meth:`_symbolic`
    (CasADi SX): the right-hand side for ``kind="continuous"``, the one-step map
    ``x[k+1]`` for ``kind="discrete"``.

    Attributes
    ----------
    name : str
    kind : {"continuous", "discrete"}
    dt_s : float or None
        Sample time of a discrete model (and of a surrogate's data).
    states, inputs : Layout
        Names and units; ``states.v_mps`` is a position. ``inputs`` lays out all of ``u``.
    controls, disturbances : Layout
        The manipulated inputs, then the measured disturbances that trail them in ``u`` (previewed
        by the controllers, never optimised; ``disturbance_names``, ``n_disturbances``,
        ``disturbance_index``).
    state_names, input_names, state_units, input_units : tuple of str
    params : mapping or object
        Parameters handed to the right-hand side.
    state_bounds, input_bounds : dict name -> (lower, upper)
    enforced_bounds : dict name -> (lower, upper)
        Bounds the plant keeps by itself; learned models project their steps onto them.
    kinematics : dict state -> state
        Known ``d(state)/dt = rate_state`` relations (not learned by identification).
    ignorable : tuple of str
        States the dynamics do not depend on (left out of identification libraries).
    scales : dict name -> float
        Typical magnitude of each signal (solver scaling); 1 where not given.
    roles : dict role -> name
        Application roles (the EV's ``"speed"`` is ``"v_mps"``).
    fit_hints : FitHints
    default_library : str
        Identification library used when a controller asks for "the nonlinear surrogate".
    substeps : int
        RK4 sub-steps of :meth:`step` per ``dt_s`` when none are given.
    excitation : ExcitationDesign or None
        How identification experiments excite the system
        (:class:`~sindyc_ev.signals.ExcitationDesign`); None: the default design, every input
        excited independently within its bounds.
    """

    kind = "continuous"
    #: Measured disturbances (the trailing entries of ``u``; set by :meth:`_init_metadata`).
    disturbances = Layout(())
    #: Learned models project every step onto :attr:`enforced_bounds`; a true system's own
    #: dynamics keep them (its steps are not altered).
    projects_steps = False
    # "file:<path>:<name>" on a system sindyc_ev.systems.load_system loaded from a file (system_source
    # reads it); unset otherwise
    _source: str

    # -- metadata -------------------------------------------------------------------------
    def _init_metadata(
        self,
        name,
        states,
        inputs,
        *,
        params=None,
        state_bounds=None,
        input_bounds=None,
        x0=None,
        kinematics=None,
        ignorable=(),
        enforced_bounds=None,
        scales=None,
        roles=None,
        fit_hints=None,
        default_library="poly2",
        substeps=10,
        dt_s=None,
        outputs=None,
        column_order=None,
        description="",
        excitation=None,
        disturbances=(),
    ) -> None:
        if not isinstance(name, str) or not name.strip():
            raise SystemDefinitionError(f"a system needs a non-empty name, got {name!r}")
        self.name = name
        self.description = str(description)
        sn, su = check_names(states, "states")
        inn, iu = check_names(inputs, "inputs")
        clash = sorted(set(sn) & set(inn))
        if clash:
            raise SystemDefinitionError(f"{name}: {clash} named both as state and as input")
        self.states, self.inputs = Layout(sn, su), Layout(inn, iu)
        self._nx, self._nu = len(sn), len(inn)
        dist = tuple(disturbances or ())
        nd = len(dist)
        if nd and (dist != inn[-nd:] or nd == len(inn)):
            raise SystemDefinitionError(
                f"{name}: the disturbances {list(dist)} must be the last entries of the inputs "
                f"{list(inn)}, after at least one manipulated input"
            )
        self.disturbances = Layout(dist, iu[len(inn) - nd :])
        self.controls = Layout(inn[: len(inn) - nd], iu[: len(inn) - nd])
        self.params = params if params is not None else {}
        self.state_bounds = _bounds_dict(state_bounds, sn, "state_bounds", name)
        self.input_bounds = _bounds_dict(input_bounds, inn, "input_bounds", name)
        self.enforced_bounds = _bounds_dict(enforced_bounds, sn, "enforced_bounds", name)
        self.kinematics = dict(kinematics or {})
        for s, rate in self.kinematics.items():
            if s not in sn or rate not in sn or s == rate:
                raise SystemDefinitionError(
                    f"{name}: kinematics {s!r} -> {rate!r} must name two different "
                    f"states of {', '.join(sn)} (d{s}/dt = {rate})"
                )
        self.ignorable = tuple(ignorable or ())
        bad = [s for s in self.ignorable if s not in sn]
        if bad:
            raise SystemDefinitionError(f"{name}: ignorable {bad} are not states ({', '.join(sn)})")
        self.scales = {}
        for key, value in (scales or {}).items():
            if key not in sn and key not in inn:
                raise SystemDefinitionError(f"{name}: scales names {key!r}, not a state or input")
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SystemDefinitionError(f"{name}: scales[{key!r}] must be a number > 0, got {value!r}")
            self.scales[key] = float(value)
        self.roles = dict(roles or {})
        for role, sig in self.roles.items():
            if sig not in sn and sig not in inn:
                raise SystemDefinitionError(f"{name}: role {role!r} names {sig!r}, not a state or input")
        self.fit_hints = fit_hints if fit_hints is not None else FitHints()
        if not isinstance(self.fit_hints, FitHints):
            raise SystemDefinitionError(f"{name}: fit_hints must be a FitHints, got {fit_hints!r}")
        for key, (lo, hi) in _bounds_dict(self.fit_hints.excitation_bounds, inn, "excitation_bounds", name).items():
            blo, bhi = self.input_bounds.get(key, (-math.inf, math.inf))
            if not (math.isfinite(lo) and math.isfinite(hi) and blo <= lo and hi <= bhi):
                raise SystemDefinitionError(
                    f"{name}: excitation_bounds[{key!r}] = ({lo:g}, {hi:g}) must be "
                    f"finite and inside the input bounds ({blo:g}, {bhi:g})"
                )
        for key, terms in dict(self.fit_hints.support).items():
            if key not in self.state_names or isinstance(terms, str) or not all(isinstance(t, str) for t in terms):
                raise SystemDefinitionError(
                    f"{name}: fit_hints.support must map a state ({', '.join(self.state_names)}) to a list of "
                    f"feature names, got {key!r}: {terms!r}"
                )
        for key, terms in dict(self.fit_hints.signs).items():
            if (
                key not in self.state_names
                or not isinstance(terms, Mapping)
                or not all(isinstance(t, str) and not isinstance(v, bool) and v in (1, -1) for t, v in terms.items())
            ):
                raise SystemDefinitionError(
                    f"{name}: fit_hints.signs must map a state ({', '.join(self.state_names)}) to a dict "
                    f"feature name -> +1 or -1, got {key!r}: {terms!r}"
                )
            if "1" in terms:
                raise SystemDefinitionError(
                    f"{name}: fit_hints.signs[{key!r}] signs the constant '1', which also collects the centring "
                    "of the linear terms; sign the physical terms only"
                )
        self.default_library = str(default_library)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise SystemDefinitionError(f"{name}: substeps must be a positive integer, got {substeps!r}")
        self.substeps = substeps
        if dt_s is not None and not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise SystemDefinitionError(f"{name}: dt_s must be a number > 0, got {dt_s!r}")
        self.dt_s = None if dt_s is None else float(dt_s)
        if outputs is not None:
            on, ou = check_names(outputs, "outputs")
            self.outputs = Layout(on, ou)
        else:
            self.outputs = Layout((), ())
        order = tuple(column_order) if column_order else sn + inn
        if sorted(order) != sorted(sn + inn):
            raise SystemDefinitionError(f"{name}: column_order must list every state and input once")
        self.column_order = order
        if x0 is None:
            x0 = np.zeros(len(sn))
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (len(sn),) or not np.all(np.isfinite(x0)):
            raise SystemDefinitionError(f"{name}: x0 must be {len(sn)} finite numbers {sn}, got {x0.tolist()}")
        self.x0 = x0
        if excitation is not None and not (
            callable(getattr(excitation, "excite", None)) and callable(getattr(excitation, "dataset_runs", None))
        ):
            raise SystemDefinitionError(
                f"{name}: excitation must be an excitation design (a "
                f"sindyc_ev.signals.ExcitationDesign), got {excitation!r}"
            )
        self.excitation = excitation
        self._step_cache: dict = {}

    # -- names ----------------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return self.states.names

    @property
    def input_names(self) -> tuple[str, ...]:
        return self.inputs.names

    @property
    def state_units(self) -> tuple[str, ...]:
        return self.states.units

    @property
    def input_units(self) -> tuple[str, ...]:
        return self.inputs.units

    @property
    def n_states(self) -> int:
        return self._nx

    @property
    def n_disturbances(self) -> int:
        """Measured disturbances: the last :attr:`n_disturbances` entries of ``u``."""
        return len(self.disturbances)

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        return self.disturbances.names

    @property
    def disturbance_index(self) -> np.ndarray:
        """Positions of the disturbances in ``u`` (empty without any)."""
        return np.arange(self._nu - len(self.disturbances), self._nu)

    @property
    def n_inputs(self) -> int:
        return self._nu

    @property
    def units(self) -> dict[str, str]:
        """Unit of every state, input and output by name."""
        out = dict(zip(self.state_names, self.state_units))
        out.update(zip(self.input_names, self.input_units))
        out.update(zip(self.outputs.names, self.outputs.units))
        return out

    def role(self, role: str) -> str:
        """The signal name that plays ``role`` (raises if the system has none)."""
        try:
            return self.roles[role]
        except KeyError:
            raise SystemDefinitionError(
                f"system {self.name!r} declares no {role!r} role (roles: {self.roles or 'none'})"
            ) from None

    def default_x0(self) -> np.ndarray:
        """The default initial state (a copy)."""
        return self.x0.copy()

    def nominal_input(self) -> np.ndarray:
        """Mid-range inputs (a finite bound where only one is given, 0 where none)."""
        lo, hi = self.bounds_arrays("input")
        out = np.where(np.isfinite(lo), lo, np.where(np.isfinite(hi), hi, 0.0))
        both = np.isfinite(lo) & np.isfinite(hi)
        out[both] = 0.5 * (lo[both] + hi[both])
        return out

    def scale_vector(self, names) -> np.ndarray:
        """:attr:`scales` of ``names`` (1 where none is given)."""
        return np.array([self.scales.get(n, 1.0) for n in names])

    def bounds_arrays(self, which: str = "state") -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` arrays of the ``"state"``, ``"input"`` or ``"enforced"`` (state) bounds
        (±inf where none)."""
        tables = {
            "state": (self.state_names, self.state_bounds),
            "input": (self.input_names, self.input_bounds),
            "enforced": (self.state_names, self.enforced_bounds),
        }
        if which not in tables:
            raise UsageError(f"bounds_arrays takes 'state', 'input' or 'enforced', got {which!r}")
        names, bounds = tables[which]
        lo = np.array([bounds.get(n, (-np.inf, np.inf))[0] for n in names])
        hi = np.array([bounds.get(n, (-np.inf, np.inf))[1] for n in names])
        return lo, hi

    def params_warning(self) -> str | None:
        """What a user fitting this system to their own logs should know about its parameters (e.g.
        that they are only an example's defaults), or None; :func:`~sindyc_ev.identification.logs.dataset_from_logs`
        reports it. None here; a system class with example parameters overrides it."""
        return None

    def params_dict(self) -> dict:
        """The parameters as a plain JSON-ready dictionary."""
        p = self.params
        if hasattr(p, "to_dict"):
            return p.to_dict()
        return {k: (float(v) if isinstance(v, (int, float, np.number)) else v) for k, v in dict(p).items()}

    # -- evaluation: subclasses ------------------------------------------------------------
    def _numeric(self, xs, us):  # pragma: no cover - abstract
        """Right-hand side (continuous) or next state (discrete) of rows ``xs[i]``, ``us[j]``."""
        raise NotImplementedError

    def _symbolic(self, x, u):  # pragma: no cover - abstract
        """The same for CasADi SX column vectors; returns an SX column."""
        raise NotImplementedError

    def check_step(self, x, u) -> None:
        """Raise if applying ``u`` at ``x`` leaves the model's domain (default: nothing to check)."""

    def step_checker(self):
        """:meth:`check_step` for a loop that checks one sample at a time (:func:`~sindyc_ev.simulation.simulate`):
        ``check_step`` itself, unless the system has a cheaper form of it for single samples (one object per loop,
        the same decisions)."""
        return self.check_step

    # -- numeric --------------------------------------------------------------------------
    def _check_xu(self, x, u):
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape[-1:] != (self._nx,):
            raise DataError(f"{self.name}: x must have {self.n_states} columns {self.state_names}, got shape {x.shape}")
        if u.shape[-1:] != (self._nu,):
            raise DataError(f"{self.name}: u must have {self.n_inputs} columns {self.input_names}, got shape {u.shape}")
        return x, u

    def _evaluate(self, x, u) -> np.ndarray:
        x, u = self._check_xu(x, u)
        shape = x.shape[:-1] if x.shape[:-1] == u.shape[:-1] else np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        out = self._numeric(_columns(x), _columns(u))
        return _stack(out, shape, self.n_states, self.name)

    def rhs(self, x, u) -> np.ndarray:
        """Vectorised ``dx/dt`` on the full state.

        Parameters
        ----------
        x : array-like of shape (n_states,) or (..., n_states)
        u : array-like of shape (n_inputs,) or (..., n_inputs)

        Returns
        -------
        ndarray of the broadcast shape of ``x`` and ``u``
            For a discrete model: the secant rate ``(F(x, u) − x) / dt_s``.
        """
        if self.kind == "discrete":
            x = np.asarray(x, dtype=float)
            return (self.step(x, u) - x) / self.dt_s
        return self._evaluate(x, u)

    def project(self, x) -> np.ndarray:
        """``x`` clipped onto :attr:`enforced_bounds` (a copy)."""
        x = np.array(x, dtype=float, copy=True)
        for name, (lo, hi) in self.enforced_bounds.items():
            i = self.states.index(name)
            x[..., i] = np.clip(x[..., i], lo, hi)
        return x

    def _resolve_dt(self, dt_s):
        if self.kind == "discrete":
            if dt_s is not None and abs(float(dt_s) - self.dt_s) > 1e-9 * self.dt_s:
                raise SystemDefinitionError(
                    f"{self.name} is a discrete model of step {self.dt_s:g} s; it cannot step "
                    f"{float(dt_s):g} s (use dt = {self.dt_s:g} s)"
                )
            return self.dt_s
        dt = self.dt_s if dt_s is None else dt_s
        if dt is None or not (math.isfinite(dt) and dt > 0):
            raise SystemDefinitionError(f"{self.name}: step() needs dt_s > 0, got {dt!r}")
        return float(dt)

    def step(self, x, u, dt_s: float | None = None, substeps: int | None = None) -> np.ndarray:
        """State after ``dt_s`` with ``u`` held (numpy, vectorised over leading axes).

        Continuous: ``substeps`` RK4 steps of :meth:`rhs` (default :attr:`substeps`);
        discrete: the model's map (``dt_s`` must be its own). A learned model
        (:attr:`projects_steps`) projects the result onto :attr:`enforced_bounds`.
        """
        dt = self._resolve_dt(dt_s)
        if self.kind == "discrete":
            xn = self._evaluate(x, u)
        else:
            x, u = self._check_xu(x, u)
            n = self.substeps if substeps is None else int(substeps)
            xn = rk4(self._evaluate, x, u, dt / n, n)
        return self.project(xn) if self.projects_steps and self.enforced_bounds else xn

    # -- CasADi ---------------------------------------------------------------------------
    def _symbols(self):
        import casadi as ca

        x = ca.SX.sym("x", self.n_states)
        u = ca.SX.sym("u", self.n_inputs)
        return ca, x, u

    def _symbolic_checked(self, x, u):
        import casadi as ca

        try:
            out = self._symbolic(x, u)
        except SindycEvError:  # already says what is wrong (e.g. a library without closed form)
            raise
        except Exception as exc:  # the user's rhs on symbols: say what to change
            raise SystemDefinitionError(
                f"the right-hand side of {self.name!r} cannot be evaluated on CasADi symbols "
                f"({type(exc).__name__}: {exc}); write it with sindyc_ev.smath (sm.sin, sm.if_else, "
                "sm.fmax, ...) instead of math/numpy functions or a Python `if` on a state"
            ) from exc
        out = _vertcat(ca, out)
        if out.shape != (self.n_states, 1):
            raise SystemDefinitionError(
                f"{self.name}: the right-hand side returns {out.shape[0]} "
                f"values for {self.n_states} states {self.state_names}"
            )
        return out

    def _fname(self, prefix: str) -> str:
        return f"{prefix}_{re.sub(r'[^A-Za-z0-9_]', '_', self.name)}"

    @cached_property
    def casadi_rhs(self):
        """CasADi function ``f(x, u) -> xdot`` (names ``x``, ``u``, ``xdot``).

        For a discrete model: the secant rate ``(F(x, u) − x) / dt_s``; prefer :attr:`casadi_step`.
        """
        ca, x, u = self._symbols()
        if self.kind == "discrete":
            xdot = (self._casadi_project(ca, self._symbolic_checked(x, u)) - x) / self.dt_s
        else:
            xdot = self._symbolic_checked(x, u)
        return ca.Function(self._fname("f"), [x, u], [xdot], ["x", "u"], ["xdot"])

    @property
    def casadi_step(self):
        """CasADi ``F(x, u) -> x_next`` at the model's own :attr:`dt_s` and :attr:`substeps`
        (see :meth:`casadi_stepper` for any other step)."""
        return self.casadi_stepper(None, None)

    def casadi_stepper(self, dt_s: float | None = None, substeps: int | None = None):
        """CasADi ``F(x, u) -> x_next`` over ``dt_s`` (compiled once per ``(dt_s, substeps)``),
        projected like :meth:`step`."""
        dt = self._resolve_dt(dt_s)
        n = self.substeps if substeps is None else int(substeps)
        key = (dt, n)
        if key not in self._step_cache:
            self._step_cache[key] = self._build_casadi_step(dt, n)
        return self._step_cache[key]

    def _build_casadi_step(self, dt: float, n: int):
        ca, x, u = self._symbols()
        if self.kind == "discrete":
            xn = self._symbolic_checked(x, u)
        else:
            xn = rk4(self.casadi_rhs, x, u, dt / n, n)
        xn = self._casadi_project(ca, xn)
        return ca.Function(self._fname("F"), [x, u], [xn], ["x", "u"], ["x_next"])

    def _casadi_project(self, ca, xn):
        if not (self.projects_steps and self.enforced_bounds):
            return xn
        rows = [xn[i] for i in range(self.n_states)]
        for name, (lo, hi) in self.enforced_bounds.items():
            i = self.states.index(name)
            if math.isfinite(lo):
                rows[i] = ca.fmax(rows[i], lo)
            if math.isfinite(hi):
                rows[i] = ca.fmin(rows[i], hi)
        return ca.vertcat(*rows)

    @cached_property
    def casadi_jacobians(self):
        """CasADi function ``(x, u) -> (df/dx, df/du, f)`` of :attr:`casadi_rhs`, exact by AD."""
        ca, x, u = self._symbols()
        xdot = self.casadi_rhs(x, u)
        return ca.Function(
            self._fname("jacobians"),
            [x, u],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, u), xdot],
            ["x", "u"],
            ["A", "B", "xdot"],
        )

    def linearize(self, x0, u0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Jacobian linearisation ``xdot ≈ A x + B u + c`` around (x0, u0), by CasADi AD."""
        x0 = np.asarray(x0, dtype=float)
        u0 = np.asarray(u0, dtype=float)
        a, b, f0 = (np.array(m, dtype=float) for m in self.casadi_jacobians(x0, u0))
        f0 = f0.ravel()
        return a, b, f0 - a @ x0 - b @ u0

    # -- conveniences ---------------------------------------------------------------------
    def describe(self) -> str:
        """A few lines: states, inputs and bounds with units."""

        def fmt(names, units, bounds):
            parts = []
            for n, un in zip(names, units):
                b = bounds.get(n)
                parts.append(f"{n} [{un}]" + (f" in [{b[0]:g}, {b[1]:g}]" if b else ""))
            return ", ".join(parts)

        lines = [
            f"{self.name} ({self.kind}{f', dt = {self.dt_s:g} s' if self.dt_s else ''})",
            f"  states: {fmt(self.state_names, self.state_units, self.state_bounds)}",
            f"  inputs: {fmt(self.controls.names, self.controls.units, self.input_bounds)}",
        ]
        if len(self.disturbances):
            lines.append(
                "  measured disturbances: " + fmt(self.disturbances.names, self.disturbances.units, self.input_bounds)
            )
        if self.kinematics:
            lines.append("  known: " + ", ".join(f"d{s}/dt = {r}" for s, r in self.kinematics.items()))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, states={list(self.state_names)}, inputs={list(self.input_names)})"


def rk4(f, x, u, h_s: float, n: int = 1):
    """``n`` classical RK4 steps of size ``h_s`` of ``f(x, u) -> xdot`` with ``u`` held (zero-order
    hold). ``f`` may be vectorised numpy (rows of samples) or a CasADi function on symbols: the one
    RK4 of the package (plant steps, surrogate rollouts, the LTV-QP's prediction)."""
    for _ in range(n):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h_s * k1, u)
        k3 = f(x + 0.5 * h_s * k2, u)
        k4 = f(x + h_s * k3, u)
        x = x + (h_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def _columns(a: np.ndarray) -> np.ndarray:
    """``a`` with its last axis first (``x[i]`` is state ``i`` over all samples); a view."""
    return a if a.ndim == 1 else (a.T if a.ndim == 2 else np.moveaxis(a, -1, 0))


def _stack(out, shape, n: int, name: str) -> np.ndarray:
    """Stack a right-hand side's rows into an array of ``shape + (n,)`` (scalars broadcast)."""
    try:
        rows = list(out)
    except TypeError:
        raise SystemDefinitionError(
            f"{name}: the right-hand side must return a list of {n} expressions, got {type(out).__name__}"
        ) from None
    if len(rows) != n:
        raise SystemDefinitionError(f"{name}: the right-hand side returns {len(rows)} values for {n} states")
    res = np.empty(shape + (n,))
    for i, r in enumerate(rows):
        res[..., i] = r
    return res


def _vertcat(ca, out):
    if isinstance(out, (ca.SX, ca.MX, ca.DM)):
        return ca.SX(out) if isinstance(out, ca.DM) else out
    return ca.vertcat(*[ca.SX(r) if isinstance(r, (int, float)) else r for r in out])


class System(BaseSystem):
    """A controlled system with named, unit-bearing states and inputs: an ODE ``dx/dt = rhs(x, u, p)``
    (``kind="continuous"``) or a step map ``x[k+1] = rhs(x[k], u[k], p)`` (``kind="discrete"``, every
    ``dt_s`` seconds).

    ``u`` is the vector the function receives: the manipulated inputs (``inputs``), then the
    measured disturbances (``disturbances``), in that order. ``system.inputs`` lays out all of
    ``u`` (so simulation, identification data and every log treat a disturbance as one more input
    column), ``system.controls`` the manipulated part a controller chooses and
    ``system.disturbances`` the trailing part it measures and previews but never optimises.

    Parameters
    ----------
    name : str
        Short name (used in file names and tables).
    states, inputs : list of (str, str)
        ``(name, unit)`` of each state and input, in the order ``rhs`` indexes them.
        Names carry their unit (``v_mps``, ``f_n``) and become CSV columns.
    rhs : callable ``rhs(x, u, p) -> list`` or None
        The time derivative (continuous) or the next state (discrete).
        ``x[i]``, ``u[j]`` by position (``u[len(inputs) + i]`` is disturbance ``i``); numpy rows
        (vectorised over samples) or CasADi
        symbols; ``p`` is :attr:`params`. Write it with :mod:`sindyc_ev.smath`. ``None``: a
        *data-only* system (names, units, bounds, known physics of a measured plant whose
        equations are unknown); :attr:`has_model` is False and evaluating it raises
        :class:`~sindyc_ev.errors.SystemDefinitionError`, so nothing that needs a true model
        (the Jacobian baseline, a noise floor) is run on it.
    params : dict or object, optional
        Parameters, passed unchanged to ``rhs`` (``p["k"]``).
    input_bounds, state_bounds : dict name -> (lower, upper), optional
        ``None`` or ±inf for a one-sided bound.
    x0 : sequence of float, optional
        Default initial state (zeros).
    outputs : list of (str, str), optional
        Names and units of the values ``output_fn`` returns.
    output_fn : callable ``output_fn(x, u, p) -> list``, optional
    kinematics : dict state -> state, optional
        Known physics: ``{"s_m": "v_mps"}`` declares ``ds/dt = v`` (identification does not learn it).
    ignorable : sequence of str, optional
        States the right-hand side does not depend on (left out of identification libraries).
    enforced_bounds : dict name -> (lower, upper), optional
        Bounds the plant keeps by itself (``{"v_mps": (0, None)}``: a vehicle stops, it does not
        reverse); learned models (surrogates) project their steps onto them and controllers
        treat them as hard constraints.
    scales : dict name -> float, optional
        Typical magnitudes for solver scaling.
    roles : dict role -> name, optional
        Application roles (see :mod:`sindyc_ev.ev.roles`).
    fit_hints : FitHints, optional
    default_library : str, default="poly2"
        Library of "the nonlinear surrogate" of this system.
    substeps : int, default=10
        RK4 sub-steps per step of the plant.
    column_order : sequence of str, optional
        Order of the columns in CSV files (default: states, then inputs).
    description : str, optional
    kind : {"continuous", "discrete"}, default="continuous"
        ``"discrete"``: ``rhs`` is the one-step map over ``dt_s`` (no integration anywhere: the
        simulator iterates it, the NMPC uses it as its dynamics, the QPs linearise it).
    dt_s : float, optional
        Sample time of a discrete system (required there; the only step it can take); for a
        continuous one, the default step of :meth:`step`.
    disturbances : list of (str, str), optional
        Measured disturbances (ambient temperature, a known load): inputs the controller does not
        choose but measures and previews over its horizon. They follow the manipulated inputs in
        ``u``; ``input_bounds`` may give their range (used by excitation and checks).
    excitation : ExcitationDesign, optional
        The system's own excitation design for identification
        (:class:`~sindyc_ev.signals.ExcitationDesign`: the signals :func:`~sindyc_ev.signals.excite`
        runs and the runs of a dataset); default: every input excited independently within its
        bounds. The EV models carry the EV's (:mod:`sindyc_ev.ev.excitation`).
    """

    kind = "continuous"

    def __init__(
        self,
        name,
        states,
        inputs,
        rhs,
        params=None,
        input_bounds=None,
        state_bounds=None,
        x0=None,
        *,
        outputs=None,
        output_fn=None,
        kinematics=None,
        ignorable=(),
        enforced_bounds=None,
        scales=None,
        roles=None,
        fit_hints=None,
        default_library="poly2",
        substeps=10,
        column_order=None,
        description="",
        excitation=None,
        kind="continuous",
        dt_s=None,
        disturbances=None,
    ):
        if kind not in ("continuous", "discrete"):
            raise SystemDefinitionError(f"{name!r}: kind must be 'continuous' or 'discrete', got {kind!r}")
        if kind == "discrete" and dt_s is None:
            raise SystemDefinitionError(f"{name!r}: a discrete system needs dt_s, the step of its map (e.g. dt_s=0.1)")
        self.kind = kind
        dist = ()
        if disturbances is not None:
            dn, du = check_names(disturbances, "disturbances")
            dist = tuple(zip(dn, du))
        if rhs is not None and not callable(rhs):
            raise SystemDefinitionError(
                f"{name!r}: rhs must be a function rhs(x, u, p) -> list (or None for a data-only system), got {rhs!r}"
            )
        if params is not None and not isinstance(params, Mapping) and not hasattr(params, "to_dict"):
            raise SystemDefinitionError(f"{name!r}: params must be a dict name -> value, got {params!r}")
        if (outputs is None) != (output_fn is None):
            raise SystemDefinitionError(f"{name!r}: give both outputs (names) and output_fn, or neither")
        self._rhs = rhs
        self._output_fn = output_fn
        if dist:
            inputs = list(zip(*check_names(inputs, "inputs"))) + list(dist)
        self._init_metadata(
            name,
            states,
            inputs,
            dt_s=dt_s,
            disturbances=tuple(n for n, _ in dist),
            params=dict(params) if isinstance(params, Mapping) else params,
            state_bounds=state_bounds,
            input_bounds=input_bounds,
            x0=x0,
            kinematics=kinematics,
            ignorable=ignorable,
            enforced_bounds=enforced_bounds,
            scales=scales,
            roles=roles,
            fit_hints=fit_hints,
            default_library=default_library,
            substeps=substeps,
            outputs=outputs,
            column_order=column_order,
            description=description,
            excitation=excitation,
        )
        self._check_numeric()

    @property
    def has_model(self) -> bool:
        """False for a data-only system (``rhs=None``): it has no equations to evaluate."""
        return self._rhs is not None

    def _no_model(self):
        raise SystemDefinitionError(
            f"{self.name!r} is a data-only system (rhs=None): it has no equations; "
            "only its names, units, bounds and known physics can be used"
        )

    def _numeric(self, xs, us):
        if self._rhs is None:
            self._no_model()
        return self._rhs(xs, us, self.params)

    def _symbolic(self, x, u):
        if self._rhs is None:
            self._no_model()
        return self._rhs(x, u, self.params)

    def _check_numeric(self) -> None:
        """Evaluate the right-hand side once at x0 (an error now beats one deep in a solver)."""
        if self._rhs is None:
            return
        u = self.nominal_input()
        try:
            with np.errstate(all="ignore"):
                xdot = self._evaluate(self.x0, u)
        except SystemDefinitionError:
            raise
        except Exception as exc:
            raise SystemDefinitionError(
                f"the right-hand side of {self.name!r} fails at x0 = "
                f"{self.x0.tolist()}, u = {u.tolist()}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if not np.all(np.isfinite(xdot)):
            raise SystemDefinitionError(
                f"the right-hand side of {self.name!r} is not finite at x0 = "
                f"{self.x0.tolist()}, u = {u.tolist()}: {xdot.tolist()}"
            )

    def output(self, x, u) -> dict[str, np.ndarray]:
        """The declared outputs at ``(x, u)`` by name (numpy, vectorised)."""
        if self._output_fn is None:
            return {}
        x, u = self._check_xu(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        vals = self._output_fn(_columns(x), _columns(u), self.params)
        return {n: np.broadcast_to(np.asarray(v, dtype=float), shape).copy() for n, v in zip(self.outputs.names, vals)}

    @cached_property
    def casadi_outputs(self):
        """CasADi function ``(x, u) -> outputs`` (one output per declared name)."""
        if self._output_fn is None:
            raise SystemDefinitionError(f"system {self.name!r} declares no outputs")
        ca, x, u = self._symbols()
        vals = self._output_fn(x, u, self.params)
        return ca.Function(
            self._fname("outputs"), [x, u], [ca.SX(v) for v in vals], ["x", "u"], list(self.outputs.names)
        )

    def replace_params(self, params) -> System:
        """A copy of this system with other parameters (the same equations)."""
        new = object.__new__(type(self))
        cached = {k for k in dir(type(self)) if isinstance(getattr(type(self), k, None), cached_property)}
        new.__dict__.update({k: v for k, v in self.__dict__.items() if k not in cached})  # built anew
        new.params = dict(params) if isinstance(params, Mapping) else params
        new._step_cache = {}
        new._check_numeric()
        return new
