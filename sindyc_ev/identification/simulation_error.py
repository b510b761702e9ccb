"""Simulation-error SINDyC: sparse coefficients and latent states fitted on the free-run output error.

A one-step SINDyC fit regresses measured rates on measured states; it needs every state
logged and it minimises an error (one step ahead) that is not the one a simulation makes.
:class:`SimulationErrorSINDyC` fits the same kind of model — a sparse polynomial right-hand
side in scaled coordinates, the same :class:`~.surrogate.Surrogate` the controllers use — by
minimising the output error of its *simulation* over the records, so states without a log
column (latent) are simply part of the state:

1. **First latent estimate** (:func:`first_latent_estimate`): the rate of a logged position
   (``system.kinematics``) by a Savitzky–Golay derivative; any other latent state as the
   input passed through a first-order lag whose time constant is that of a linear ARX fit of
   the output (the upstream part of a cascade), scaled onto the output's range. The caller may
   give its own (a physics guess).
2. **One-step initialisation**: :class:`~.estimator.SINDyCEstimator` on the records completed
   with that estimate (least squares, threshold 0): it fixes the library, the scaling and the
   starting coefficients.
3. **Multiple shooting** (CasADi + IPOPT, exact derivatives of the surrogate's right-hand side):
   each record is cut into segments of ``shooting_samples``; the unknowns are the active
   coefficients and the state at each segment start (the first one is the record's initial
   state, latent part included); continuity between segments is an equality constraint, the
   objective the mean squared output error (each output divided by its spread) plus a small
   ridge on the coefficients, which also pins the scale of a latent state (only its effect on the
   outputs is observed).
4. **Sparsity in the loop**: coefficients below ``threshold`` (scaled coordinates, as STLSQ's)
   are set to zero and the problem is solved again on the remaining ones, until the support
   stops changing.

5. **Rescaling on the fitted simulation**: a feature's column gain brings it to unit RMS on the data, and for
   a latent state those are its first estimate; an expression feature of a latent state whose gain on the
   first fit's simulation differs from it by more than :data:`RESCALE_RATIO` is rescaled (the same model,
   each coefficient times old/new gain) and the fit solved again from that solution (``rescaled_features_``).

A known structure restricts each equation to some terms (``support``), and the physics may sign some
coefficients (``signs``); a long record is fitted on every k-th sample and simulated at its own step
(``fit_every``, :func:`auto_fit_every`).

The conditioning of the estimate is reported (``conditioning_``): the condition number of the
output-error Jacobian with respect to the active coefficients and the latent initial states of
the single-shooting simulation, columns normalised.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from sindyc_ev.errors import IdentificationError
from sindyc_ev.io import check_not_interrupted
from sindyc_ev.parallel import map_threads

__all__ = [
    "SimulationErrorSINDyC",
    "first_latent_estimate",
    "latent_columns",
    "identify_simulation",
    "DEFAULT_SIM_THRESHOLDS",
    "default_simulation_library",
    "auto_fit_every",
    "MAX_FIT_SAMPLES",
]

#: Thresholds of the simulation-error sweep (scaled coordinates), each fit warm-started from the last
#: (0.3 was never chosen on the validation blocks of the Cascaded Tanks or EMPS and cost a solve).
DEFAULT_SIM_THRESHOLDS = (0.0, 0.03, 0.1)


#: Margin (share of the first estimate's range) of a latent state's node box: its scale and offset are
#: not observed, so the first estimate's range says little about the fitted one's.
LATENT_MARGIN = 2.0

#: A latent state's expression feature whose unit-RMS gain on the fitted simulation differs from the one on the
#: first estimate by more than this factor is rescaled and the fit solved again (:meth:`SimulationErrorSINDyC._rescaled`).
RESCALE_RATIO = 10.0

#: Samples of the training records the NLP holds at most; longer records are fitted on every k-th sample.
MAX_FIT_SAMPLES = 3000


def auto_fit_every(trajectories, max_samples: int = MAX_FIT_SAMPLES) -> int:
    """The ``fit_every`` that keeps the NLP within ``max_samples`` samples of the training records (1 for
    short records such as the Cascaded Tanks' 1024; 7 for the 19 873 samples of EMPS's 1-kHz training block,
    9 for its whole record)."""
    n = sum(int(tr.time_s.size) for tr in trajectories)
    return max(1, math.ceil(n / max_samples))


def default_simulation_library(system) -> str:
    """The library a simulation-error fit uses when none is given: the affine terms plus the product
    features the system declares (``linear+features``), else ``linear``. A free run of a low-order
    model stays where the data were (a degree-2 polynomial with a latent state extrapolates: on the
    Cascaded Tanks its validation error is about twice the affine one's)."""
    features = tuple(getattr(getattr(system, "fit_hints", None), "product_features", None) or ())
    return "linear+features" if features else "linear"


def latent_columns(trajectories, state_names) -> list[int]:
    """Indices of the states that are NaN throughout every record (not measured)."""
    x = np.vstack([np.asarray(tr.states, float) for tr in trajectories])
    return [i for i in range(len(state_names)) if np.all(np.isnan(x[:, i]))]


def _arx_time_constant(y: np.ndarray, u: np.ndarray, dt_s: float) -> float:
    """Time constant of the least-squares first-order ARX ``y[k+1] = a y[k] + b·u[k] + c``."""
    a_mat = np.column_stack([y[:-1], u[:-1], np.ones(y.size - 1)])
    a = float(np.linalg.lstsq(a_mat, y[1:], rcond=None)[0][0])
    if not 0.0 < a < 1.0:
        return 10.0 * dt_s
    return -dt_s / math.log(a)


def _lowpass(u: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    a = math.exp(-dt_s / tau_s)
    out = np.empty_like(u)
    out[0] = u[0]
    for k in range(1, u.size):
        out[k] = a * out[k - 1] + (1 - a) * u[k - 1]
    return out


def first_latent_estimate(trajectories, system, latent, dt_s: float) -> list[np.ndarray]:
    """The records' states with each latent column filled by a first estimate (module docstring)."""
    from scipy.signal import savgol_filter

    names = list(system.state_names)
    measured = [i for i in range(len(names)) if i not in latent]
    rate_of = {names.index(r): names.index(p) for p, r in system.kinematics.items()}
    out = []
    for tr in trajectories:
        x = np.array(tr.states, dtype=float, copy=True)
        u = np.asarray(tr.inputs, float)
        y = x[:, measured[0]]
        tau = _arx_time_constant(y, u[:, 0], dt_s)
        for i in latent:
            if i in rate_of and rate_of[i] in measured:
                n = x.shape[0]
                win = max(5, min(2 * (n // 40) + 1, 51))
                x[:, i] = savgol_filter(x[:, rate_of[i]], win, 2, deriv=1, delta=dt_s)
            else:
                z = _lowpass(u[:, 0], 0.5 * tau, dt_s)
                span = np.ptp(z) or 1.0
                x[:, i] = y.min() + (z - z.min()) / span * (np.ptp(y) or 1.0)
        out.append(x)
    return out


class SimulationErrorSINDyC(BaseEstimator):
    """SINDyC fitted on the free-run output error, latent states included (module docstring).

    Parameters
    ----------
    library : str, default="poly2"
        A name of :data:`~.libraries.LIBRARIES` with a closed form (polynomials).
    threshold : float, default=0.0
        Coefficients below it (scaled coordinates) are removed inside the loop.
    dt_s : float, default=1.0
    shooting_samples : int, default=1
        Samples per multiple-shooting segment (1: every sample's state is a variable, the most
        robust start far from the solution, and the fastest to build with CasADi's ``map``).
    ridge : float, default=1e-6
        Weight of the squared coefficients in the objective.
    max_iter : int, default=300
        IPOPT iterations per solve.
    max_iter_warm : int, default=100
        IPOPT iterations per solve of a warm-started fit (``init`` given: the next threshold of a sweep,
        a :meth:`refit`), which starts near its solution; the status is recorded.
    start_seed : int, optional
        A multiple-start fit's seed: the latent states' first estimate is perturbed by Gaussian noise of
        :data:`START_SPREAD` of its range, so IPOPT starts elsewhere (:func:`identify_simulation`'s
        ``starts``). None: the estimate as it is.
    threads : int, optional
        Threads that evaluate the NLP's shooting segments (CasADi's ``map`` on threads, at most one per
        segment; each segment is evaluated whole on one thread, so any count gives the same numbers to the
        last digit). None: every core in this process's affinity mask. With ``jit`` the count is part of
        the generated code: another count compiles once more.
    jit : bool, default=False
        Evaluate the NLP's functions as machine code: CasADi's generated C, built by the system's C
        compiler and kept on disk under a hash of the code (:mod:`sindyc_ev.codegen`), so a second fit
        of the same problem (and ``threads`` count) compiles nothing; the same iterates as the interpreted
        functions.
    support : dict, optional
        ``{learned state: feature names}``: the only terms each equation may use (a structure the
        physics gives, e.g. Torricelli's ``u`` and ``sqrt(h1)`` for an upper tank); the start is then a
        least-squares one-step fit on those terms. Default: every feature of the library.
    signs : dict, optional
        ``{learned state: {feature name: +1 or -1}}``: coefficients the physics signs (an inflow adds,
        an outflow drains), kept as bounds in every IPOPT solve and in the one-step start on a
        ``support`` (bounded least squares, :func:`scipy.optimize.lsq_linear`). A feature's scale is
        positive, so the sign is the physical term's; the constant ``"1"`` (which also collects the
        centring of the linear terms) cannot be signed. Default: the system's
        (:attr:`~sindyc_ev.system.FitHints.signs`) when the library holds every term it names, else none.
    fit_every : int, default=1
        The NLP uses every k-th sample (inputs averaged over each k samples); the model is simulated
        and scored at the records' own step (a 1-kHz record fitted on a coarser grid).
    hessian : {"exact", "limited-memory"}, default="exact"
        IPOPT's Hessian of the Lagrangian.
    max_rounds : int, default=6
        Solves of the thresholding loop.
    substeps : int, default=2
        RK4 sub-steps per sample.
    inputs_linear : bool, default=False
    node_margin : float, default=0.5
        Segment-start states are kept within the data's range widened by this share of it.
    clip_states : bool, default=True
        The fitted surrogate keeps its states within that same box when it is simulated
        (``enforced_bounds``): a polynomial that leaves the region it was fitted on saturates
        instead of diverging, as the tanks' levels do. False: only the system's own bounds.

    Attributes
    ----------
    surrogate_ : Surrogate
        ``info["latent_states"]``, ``info["latent_x0_prior"]`` (the latent states' mean over the
        fitted simulations), ``info["latent_scale"]``, ``info["fit"] = "simulation error"``.
    coef_ : ndarray
    latent_state_names_, output_names_ : tuple of str
    x0_ : list of ndarray
        Fitted initial state of each training record.
    objective_ : float
    conditioning_ : dict
    init_surrogate_ : Surrogate
        The one-step fit on the first latent estimate.
    fit_time_s_ : float
    """

    def __init__(
        self,
        library="poly2",
        threshold=0.0,
        dt_s=1.0,
        shooting_samples=1,
        ridge=1e-6,
        max_iter=300,
        max_rounds=6,
        substeps=2,
        inputs_linear=False,
        node_margin=0.5,
        clip_states=True,
        support=None,
        signs=None,
        fit_every=1,
        hessian="exact",
        max_iter_warm=100,
        start_seed=None,
        jit=False,
        threads=None,
    ):
        self.library = library
        self.threshold = threshold
        self.dt_s = dt_s
        self.shooting_samples = shooting_samples
        self.ridge = ridge
        self.max_iter = max_iter
        self.max_rounds = max_rounds
        self.substeps = substeps
        self.inputs_linear = inputs_linear
        self.node_margin = node_margin
        self.clip_states = clip_states
        self.support = support
        self.signs = signs
        self.fit_every = fit_every
        self.hessian = hessian
        self.max_iter_warm = max_iter_warm
        self.start_seed = start_seed
        self.jit = jit
        self.threads = threads

    def _check_params(self) -> None:
        for name in ("shooting_samples", "fit_every"):
            v = getattr(self, name)
            if not _is_count(v):
                raise IdentificationError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("threshold", "ridge", "node_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise IdentificationError(f"{name} must be a finite number >= 0, got {v!r}")
        t = self.threads
        if t is not None and not _is_count(t):
            raise IdentificationError(f"threads must be None or an integer >= 1, got {t!r}")

    # -- fit ----------------------------------------------------------------------------------
    def fit(self, x, *, system, latent_estimate=None, init=None, keep_support=False):
        """Fit on records ``x`` (list of Trajectory; latent columns NaN) of ``system``.

        Parameters
        ----------
        x : list of Trajectory
        system : BaseSystem
            Names, units, bounds and known physics (a data-only system will do).
        latent_estimate : list of ndarray, optional
            The records' full states with a first latent estimate (default:
            :func:`first_latent_estimate`).
        init : SimulationErrorSINDyC, optional
            A fitted estimator whose surrogate starts this fit (a sweep over thresholds warm-starts
            each fit from the previous one); its states start the nodes when the records are its
            own, else its simulation of ``x`` from its first fitted initial state.
        keep_support : bool, default=False
            With ``init``: keep its active terms, no thresholding (:meth:`refit`).

        Returns
        -------
        self
        """
        from sindyc_ev.identification.estimator import SINDyCEstimator

        t0 = time.perf_counter()
        self._check_params()
        if keep_support and init is None:
            raise IdentificationError("keep_support needs init: the fit whose active terms are kept")
        self._keep_support = bool(keep_support)
        self._rescale_warm = False  # set for the solve that follows a rescaling only
        self._declared_support = dict(getattr(getattr(system, "fit_hints", None), "support", None) or {})
        self._declared_signs = dict(getattr(getattr(system, "fit_hints", None), "signs", None) or {})
        if self.signs:  # what can be checked before any solve
            _check_signs(self.signs, [n for n in system.state_names if n not in getattr(system, "kinematics", {})])
        if self.signs or self.support:  # the terms they name: in the library's features (refused before any solve)
            self._check_named_terms(system)
        if int(self.fit_every) > 1:
            return self._fit_coarse(list(x), system, latent_estimate, init, t0)
        trajs = list(x)
        names = list(system.state_names)
        latent = latent_columns(trajs, names)
        self.latent_state_names_ = tuple(names[i] for i in latent)
        self.output_names_ = tuple(n for i, n in enumerate(names) if i not in latent)
        problem = None
        if init is not None:
            sur0 = init.init_surrogate_
            same = len(init.states_) == len(trajs) and all(
                a.shape[0] == t.time_s.size for a, t in zip(init.states_, trajs)
            )
            states = init.states_ if same else init.simulate_records(trajs)
            if same and init.shooting_samples == self.shooting_samples:
                problem = init._problem  # the same records and scaling: only the threshold differs
        else:
            states = (
                latent_estimate
                if latent_estimate is not None
                else first_latent_estimate(trajs, system, latent, self.dt_s)
            )
            if latent and self.library != "linear" and latent_estimate is None:  # a linear OE model refines it
                lin = SimulationErrorSINDyC(
                    **dict(self.get_params(), library="linear", threshold=0.0, support=None, signs={}, start_seed=None)
                )
                states = lin.fit(trajs, system=system, latent_estimate=states).states_
                self.linear_init_ = lin
            if self.start_seed is not None and latent:
                states = _perturbed(states, latent, int(self.start_seed))
            filled = [tr.replace(states=s) for tr, s in zip(trajs, states)]
            # with a support, only its terms are fitted: the rank guard is the support's (in
            # :meth:`_restricted`), not the whole library's (whose gates may sum to a linear term)
            restricted = self.support is not None or bool(self._declared_support)
            for allow in (True, False) if restricted else (False,):
                one = SINDyCEstimator(
                    library=self.library,
                    thresholds=(0.0,),
                    dt_s=self.dt_s,
                    substeps=self.substeps,
                    window_s=20 * self.dt_s,
                    inputs_linear=self.inputs_linear,
                    exclusion=None,
                    allow_ill_conditioned=allow,
                )
                one.fit(filled, validation=filled, system=system)
                if not allow or not one.warnings_ or self._support(one.surrogate_) is not None:
                    break  # else: the declared support does not apply to this library; the full guard
            sur0 = self._restricted(one.surrogate_, filled)
        self.init_surrogate_ = sur0
        start = None if init is None else init.coef_
        self._iter_cap = int(self.max_iter) if init is None else min(int(self.max_iter), int(self.max_iter_warm))
        coef, nodes, obj = self._solve_loop(sur0, trajs, states, latent, problem, start)
        self.rescaled_features_ = {} if init is None else dict(getattr(init, "rescaled_features_", {}))
        if init is None and latent:
            rescaled = self._rescaled(sur0, coef, latent, trajs, nodes)
            if rescaled is not None:  # the same model, its columns scaled on the fitted states: solved again
                sur0, start, fitted = rescaled
                self.init_surrogate_ = sur0
                self._rescale_warm = True
                coef, nodes, obj = self._solve_loop(sur0, trajs, fitted, latent, None, start)
                self._rescale_warm = False
        self.coef_, self.objective_, self._last_nodes = coef, obj, nodes
        self.surrogate_ = self._with_coef(sur0, coef, latent, trajs, nodes)
        self.states_ = self._simulate_all(self.surrogate_, trajs)
        self.x0_ = [s[0] for s in self.states_]
        self._set_latent_info(latent)
        self.conditioning_ = self._conditioning(self.surrogate_, trajs, latent)
        self.fit_time_s_ = time.perf_counter() - t0
        self.surrogate_.info.update(
            conditioning=self.conditioning_, fit_time_s=self.fit_time_s_, objective=self.objective_
        )
        if self.rescaled_features_:
            self.surrogate_.info["rescaled_features"] = self.rescaled_features_
        return self

    def refit(self, x, *, system):
        """The same model structure refitted on records ``x`` (e.g. training and validation together).

        The active terms are the ones chosen on validation; refitting on more data re-estimates their
        coefficients and the latent initial states, warm-started from this fit, with no thresholding:
        pruning again could drop a term the validation free run relied on (a rarely excited one, such
        as an overflow gate, whose scaled coefficient sits near the threshold) and would hand back a
        structure nobody validated. IPOPT starts from this fit with a small barrier parameter
        (:data:`WARM_MU_INIT`), so that it refines this model rather than leaving its basin. Returns a new
        fitted estimator; ``self`` is unchanged.
        """
        return type(self)(**self.get_params()).fit(x, system=system, init=self, keep_support=True)

    def _fit_coarse(self, trajs, system, latent_estimate, init, t0):
        """``fit_every = k > 1``: the NLP on every k-th sample (inputs averaged over each k samples, the
        zero-order hold of the coarse step), the model then simulated at the records' own step.

        The right-hand side is continuous in time, so the coefficients fitted on the coarse grid are
        those of the fine one; ``states_`` (and every score made from the surrogate) are at the fine step.
        """
        k = int(self.fit_every)
        if any(tr.time_s.size < 3 * k for tr in trajs):
            raise IdentificationError(f"fit_every={k}: a record is shorter than 3 coarse steps ({3 * k} samples)")
        coarse = [_coarsen(tr, k) for tr in trajs]
        est_c = None if init is None else getattr(init, "coarse_", None)
        if init is not None and est_c is None:
            raise IdentificationError("fit_every > 1 warm-starts only from a fit with the same fit_every")
        guess = (
            None
            if latent_estimate is None
            else [np.asarray(s, float)[::k][: c.time_s.size] for s, c in zip(latent_estimate, coarse)]
        )
        inner = SimulationErrorSINDyC(**dict(self.get_params(), fit_every=1, dt_s=self.dt_s * k))
        inner.fit(coarse, system=system, latent_estimate=guess, init=est_c, keep_support=self._keep_support)
        self.coarse_ = inner
        for name in (
            "coef_",
            "objective_",
            "latent_state_names_",
            "output_names_",
            "init_surrogate_",
            "solver_status_",
            "support_",
            "signs_",
            "rescaled_features_",
        ):
            setattr(self, name, getattr(inner, name))
        self._problem, self._last_nodes = None, None
        data_sur = _with_dt(inner.surrogate_, self.dt_s)
        data_sur.info.update(fit_every=k, fit_dt_s=self.dt_s * k)
        self.surrogate_ = data_sur
        self._coarse_x0 = list(inner.x0_)
        self.states_ = self._simulate_all(self.surrogate_, trajs)
        self.x0_ = [st[0] for st in self.states_]
        self._set_latent_info([self.surrogate_.state_names.index(n) for n in self.latent_state_names_])
        self.conditioning_ = dict(inner.conditioning_, grid=f"the fitting grid (every {k}-th sample)")
        self.fit_time_s_ = time.perf_counter() - t0
        self.surrogate_.info.update(
            conditioning=self.conditioning_, fit_time_s=self.fit_time_s_, objective=self.objective_
        )
        return self

    def _solve_loop(self, sur0, trajs, states, latent, problem=None, start=None):
        """IPOPT solves with coefficients below ``threshold`` fixed at zero, until the support is stable.

        The problem is built once (:meth:`_build`); a removed coefficient is a variable with both
        bounds at 0, so each round only changes bounds and warm-starts from the last solution.
        """
        if problem is None:
            problem = self._build(sur0, trajs, states, latent)
        self._problem = problem
        mask = self._support_mask(sur0)
        self._sign_bounds(sur0)  # sets ``signs_`` (a reused problem holds the bounds already)
        w = problem["w0"].copy()
        if start is not None:  # warm start: the coefficients, their support and the states of a previous fit
            w[: mask.size] = np.asarray(start, float).ravel()
            mask = np.asarray(start) != 0
            w[mask.size :] = self._node_vector(problem, states)
        # a refit (keep_support) re-estimates the validated model on more data: IPOPT starts its barrier small,
        # so the iterate stays in that model's basin (the default mu_init 0.1 pushes it away, and on the tanks
        # the refit stopped at its 100-iteration cap); a sweep's warm solves keep IPOPT's defaults
        keep = bool(getattr(self, "_keep_support", False))
        warm = start is not None and (keep or bool(getattr(self, "_rescale_warm", False)))
        for _ in range(int(self.max_rounds)):
            w, obj = self._run(problem, w, mask, warm=warm)
            coef = w[: mask.size].reshape(mask.shape)
            if keep:  # a refit of a chosen structure: nothing pruned
                break
            new_mask = mask & ~(np.abs(coef) < self.threshold)
            for r in np.flatnonzero(~new_mask.any(axis=1)):  # an empty equation keeps its largest term
                new_mask[r, int(np.argmax(np.abs(coef[r]) * mask[r]))] = True
            if np.array_equal(new_mask, mask):
                break
            mask = new_mask
            w = w.copy()
            w[: mask.size][~mask.ravel()] = 0.0
        coef = np.where(mask, w[: mask.size].reshape(mask.shape), 0.0)
        return coef, self._nodes(problem, w), obj

    def _rescaled(self, sur, coef, latent, trajs, nodes):
        """``(sur, coef, states)`` with the column gains of the expression features of a latent state taken on
        the fitted simulation instead of the first latent estimate, or None when none moves by more than
        :data:`RESCALE_RATIO`.

        A gain brings a feature to unit RMS on the data so that the threshold compares terms on an equal
        footing; for a latent state the data are its first estimate, which may barely reach where the feature
        acts (the Cascaded Tanks' first estimate of the upper level hardly reaches the overflow gate: a gain
        of 1.7·10⁸ on the spill, whose coefficient then sits far below any threshold and far from IPOPT's unit
        scale). The rescaled model is the same function (each coefficient times old/new gain).
        """
        spec = sur.features_spec
        if spec is None or not spec.expressions:
            return None
        from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict

        names = set(sur.state_names[i] for i in latent)
        rows = [k for k, e in spec.expressions if e.variables() & names]
        if not rows:
            return None
        self._last_nodes = nodes
        fitted_sur = self._with_coef(sur, coef, latent, trajs, nodes)
        states = self._simulate_all(fitted_sur, trajs)
        inputs = np.vstack([np.asarray(tr.inputs, float) for tr in trajs])
        with np.errstate(all="ignore"):
            theta = sur.features(np.vstack(states), inputs)
        g_old = np.asarray(spec.gains, float)
        g_new = g_old.copy()
        for k in rows:
            rms = float(np.sqrt(np.mean(theta[:, k] ** 2)))
            if np.isfinite(rms) and rms > 0:
                g_new[k] = g_old[k] / rms
        ratio = g_new / g_old
        if np.all((ratio <= RESCALE_RATIO) & (ratio >= 1.0 / RESCALE_RATIO)):
            return None
        new_coef = np.asarray(coef, float) * (g_old / g_new)[None, :]
        feats = list(sur.feature_names or [])
        self.rescaled_features_ = {
            feats[k]: {"first_estimate_gain": float(g_old[k]), "fitted_gain": float(g_new[k])}
            for k in rows
            if g_new[k] != g_old[k]
        }
        data = surrogate_to_dict(sur)
        data["library"]["feature_gains"] = g_new.tolist()
        data["coefficients"] = new_coef.tolist()
        return surrogate_from_dict(data, "one-step fit rescaled on the fitted states"), new_coef, states

    def _restricted(self, sur, filled):
        """With a ``support``, the one-step coefficients refitted by least squares on the allowed terms only
        (central-difference rates of the completed records), so the start is a model of that structure."""
        if self._support(sur) is None:
            return sur
        from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict

        mask = self._support_mask(sur)
        lo, hi = self._sign_bounds(sur)
        il = [list(sur.state_names).index(nm) for nm in sur.learned_state_names]
        theta, rate = [], []
        for tr in filled:
            xs, us = np.asarray(tr.states, float), np.asarray(tr.inputs, float)
            theta.append(sur.features(xs[1:-1], us[1:-1]))
            rate.append((xs[2:, il] - xs[:-2, il]) / (2 * self.dt_s) / sur.y_scale)
        theta_all, rate_all = np.vstack(theta), np.vstack(rate)
        coef = np.zeros_like(sur.coef)
        for r in range(coef.shape[0]):
            cols = np.flatnonzero(mask[r])
            a = theta_all[:, cols]
            norms = np.linalg.norm(a, axis=0)
            sv = np.linalg.svd(a / np.where(norms > 0, norms, 1.0), compute_uv=False)
            if norms.min() == 0 or sv[-1] <= 1e-9 * sv[0]:
                names = [list(sur.feature_names or [])[c] for c in cols]
                raise IdentificationError(
                    f"support[{sur.learned_state_names[r]!r}]: the terms {names} are rank-deficient on the "
                    "training data (a term zero or a linear combination of the others); drop one of them "
                    "or excite the system more richly"
                )
            lo_r, hi_r = lo[r, cols], hi[r, cols]
            if np.isfinite(lo_r).any() or np.isfinite(hi_r).any():  # signed terms: bounded least squares
                from scipy.optimize import lsq_linear

                coef[r, cols] = lsq_linear(a, rate_all[:, r], bounds=(lo_r, hi_r), method="bvls").x
            else:
                coef[r, cols] = np.linalg.lstsq(a, rate_all[:, r], rcond=None)[0]
        data = surrogate_to_dict(sur)
        data["coefficients"] = coef.tolist()
        return surrogate_from_dict(data, "one-step fit on the support")

    def _check_named_terms(self, system) -> None:
        """Refuse a ``signs`` or ``support`` term that the library over ``system`` does not hold, before any solve
        (the same refusal as :meth:`_sign_bounds` and :meth:`_support_mask`, which the fit's own features check
        again)."""
        from sindyc_ev.identification.estimator import SINDyCEstimator

        est = SINDyCEstimator(library=self.library, dt_s=self.dt_s, inputs_linear=self.inputs_linear, exclusion=None)
        feats = est.library_feature_names(system)
        for name, terms in dict(self.signs or {}).items():
            _check_terms("signs", name, terms, feats)
        for name, terms in dict(self.support or {}).items():
            _check_terms("support", name, terms, feats)

    def _support(self, sur):
        """``support`` if given, else the system's (``FitHints.support``) when the library holds every term
        it names, else None (every term)."""
        return _applicable(self.support, getattr(self, "_declared_support", None), sur)

    def _signs(self, sur):
        """``signs`` if given, else the system's (``FitHints.signs``) when the library holds every term it
        names, else None."""
        return _applicable(self.signs, getattr(self, "_declared_signs", None), sur)

    def _sign_bounds(self, sur) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of each coefficient from the ``signs`` (-inf and inf where unsigned)."""
        lo, hi = np.full(sur.coef.shape, -np.inf), np.full(sur.coef.shape, np.inf)
        signs = self._signs(sur)
        self.signs_ = None if not signs else {k: dict(v) for k, v in dict(signs).items()}
        if not signs:
            return lo, hi
        _check_signs(signs, list(sur.learned_state_names))
        feats = list(sur.feature_names or [])
        for name, terms in signs.items():
            r = sur.learned_state_names.index(name)
            _check_terms("signs", name, terms, feats)
            for term, sign in terms.items():
                c = feats.index(term)
                if sign > 0:
                    lo[r, c] = 0.0
                else:
                    hi[r, c] = 0.0
        return lo, hi

    def _support_mask(self, sur) -> np.ndarray:
        """The terms allowed in each learned equation (``support``: equation -> feature names; all by default)."""
        mask = np.ones_like(sur.coef, dtype=bool)
        support = self._support(sur)
        self.support_ = None if support is None else {k: tuple(v) for k, v in dict(support).items()}
        if support is None:
            return mask
        feats = list(sur.feature_names or [])
        for name, terms in dict(support).items():
            if name not in sur.learned_state_names:
                raise IdentificationError(
                    f"support: {name!r} is not a learned state; choose among {', '.join(sur.learned_state_names)}"
                )
            _check_terms("support", name, terms, feats)
            mask[sur.learned_state_names.index(name)] = [f in terms for f in feats]
        return mask

    def _step_function(self, sur, mask=None):
        """CasADi ``F(x, u, xi) -> x_next`` (``substeps`` RK4 steps), ``xi`` the coefficients row by row."""
        import casadi as ca

        from sindyc_ev.identification.baselines import full_state_symbolic

        shape = sur.coef.shape
        n, m = len(sur.state_names), len(sur.input_names)
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        xi = ca.SX.sym("xi", shape[0] * shape[1])
        coef = ca.reshape(xi, shape[1], shape[0]).T  # row-major, as numpy's ravel
        reads_raw = sur._raw_ok

        def f(xx):
            xs = ca.vertcat(*[xx[int(i)] for i in sur._is])
            q = ca.vertcat((xs - sur.x_center) / sur.x_scale, u / sur.u_scale)
            raw = ca.vertcat(xs, u) if reads_raw else None
            learned = ca.mtimes(coef, sur.features_spec.casadi(q, raw)) * ca.DM(sur.y_scale)
            return full_state_symbolic(xx, learned, sur._il, sur._kin, "continuous", sur.dt_s)

        h = self.dt_s / int(self.substeps)
        xn = x
        for _ in range(int(self.substeps)):
            k1 = f(xn)
            k2 = f(xn + 0.5 * h * k1)
            k3 = f(xn + 0.5 * h * k2)
            k4 = f(xn + h * k3)
            xn = xn + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        rows = [xn[i] for i in range(n)]
        for name, (lo, hi) in sur.enforced_bounds.items():  # what the plant keeps, as the stepper does
            i = sur.state_names.index(name)
            if np.isfinite(lo):
                rows[i] = ca.fmax(rows[i], float(lo))
            if np.isfinite(hi):
                rows[i] = ca.fmin(rows[i], float(hi))
        return ca.Function("F", [x, u, xi], [ca.vertcat(*rows)])

    def _segments(self, n: int) -> list[tuple[int, int]]:
        m = int(self.shooting_samples)
        return [(a, min(a + m, n - 1)) for a in range(0, n - 1, m)]

    def _build(self, sur, trajs, states, latent) -> dict:
        """The multiple-shooting NLP (module docstring) as an IPOPT solver, its bounds and start."""
        import casadi as ca

        n = len(sur.state_names)
        meas = [i for i in range(n) if i not in latent]
        F = self._step_function(sur)
        n_xi = sur.coef.size
        xi = ca.MX.sym("xi", n_xi)
        allx = np.vstack(states)
        lo, hi = np.nanmin(allx, axis=0), np.nanmax(allx, axis=0)
        span = np.maximum(hi - lo, 1e-6)
        margin = np.full(n, float(self.node_margin))
        margin[list(latent)] = max(float(self.node_margin), LATENT_MARGIN)  # its scale and offset are free
        lo_b, hi_b = lo - margin * span, hi + margin * span
        for name, (a, b) in sur.enforced_bounds.items():  # what the plant keeps: the nodes keep it too
            i = list(sur.state_names).index(name)
            lo_b[i] = max(lo_b[i], float(a)) if np.isfinite(a) else lo_b[i]
            hi_b[i] = min(hi_b[i], float(b)) if np.isfinite(b) else hi_b[i]
        y_all = np.vstack([np.asarray(tr.states, float)[:, meas] for tr in trajs])
        y_sd = np.maximum(np.std(y_all, axis=0), 1e-9)
        coef_lo, coef_hi = self._sign_bounds(sur)
        w, w0, lbw, ubw = [xi], list(np.asarray(sur.coef, float).ravel()), [], []
        obj, cont, counts = 0, [], []
        m_len = int(self.shooting_samples)
        for r, tr in enumerate(trajs):
            y = np.asarray(tr.states, float)[:, meas]
            u = np.asarray(tr.inputs, float)
            n_s = y.shape[0]
            k_full, rest = divmod(n_s - 1, m_len)
            n_seg = k_full + (1 if rest else 0)
            counts.append(n_seg)
            s = ca.MX.sym(f"s{r}", n, n_seg)  # segment-start states, one column per segment
            w.append(ca.vec(s))
            starts = np.arange(n_seg) * m_len
            guess = np.asarray(states[r], float)[starts]
            guess = np.where(np.isfinite(guess), guess, 0.5 * (lo + hi))
            w0 += list(guess.ravel())  # column-major vec of (n, n_seg) = row by row of guess
            lbw += list(np.tile(lo_b, n_seg))
            ubw += list(np.tile(hi_b, n_seg))
            ends, pred = [], []
            if k_full:
                fm = F.mapaccum("seg", m_len).map(k_full, *map_threads(self.threads, k_full))
                xs = fm(s[:, :k_full], u[: k_full * m_len].T, ca.repmat(xi, 1, k_full * m_len))
                pred.append(xs)
                ends.append(xs[:, m_len - 1 :: m_len])
            if rest:
                xs = F.mapaccum("rest", rest)(
                    s[:, -1], u[k_full * m_len : k_full * m_len + rest].T, ca.repmat(xi, 1, rest)
                )
                pred.append(xs)
                ends.append(xs[:, -1])
            xs = ca.horzcat(*pred)  # states at samples 1 .. n_s - 1
            err = ca.horzcat((s[meas, 0] - y[0]) / y_sd, (xs[meas, :] - y[1:].T) / ca.repmat(ca.DM(y_sd), 1, n_s - 1))
            obj = obj + ca.sumsqr(err)
            if n_seg > 1:
                cont.append(ca.vec(ca.horzcat(*ends)[:, : n_seg - 1] - s[:, 1:]))
        f = obj / y_all.shape[0] + self.ridge * ca.sumsqr(xi)
        g = ca.vertcat(*cont) if cont else ca.MX(0, 1)
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.max_iter": int(self.max_iter),
            "ipopt.tol": 1e-9,
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.sb": "yes",
            "ipopt.hessian_approximation": self.hessian,
            "show_eval_warnings": False,
        }  # IPOPT backs off from a trial point that overflows
        nlp: dict[str, Any] = {"x": ca.vertcat(*w), "f": f, "g": g}
        opts["jac_g"] = self._constraint_jacobian(F, trajs, counts, int(g.shape[0]))
        if self.hessian == "exact":
            opts["hess_lag"] = self._lagrangian_hessian(F, trajs, counts, meas, y_sd, y_all.shape[0], int(g.shape[0]))
        solver = _nlpsol(nlp, opts, bool(self.jit))
        return {
            "solver": solver,
            "nlp": nlp,
            "opts": opts,
            "max_iter": int(self.max_iter),
            "w0": np.asarray(w0, float),
            "lbw": np.asarray(lbw, float),
            "ubw": np.asarray(ubw, float),
            "n_g": int(g.shape[0]),
            "n_xi": n_xi,
            "coef_lo": coef_lo.ravel(),
            "coef_hi": coef_hi.ravel(),
            "n": n,
            "counts": counts,
            "box": (lo_b, hi_b),
            "jit": bool(self.jit),
        }

    def _lagrangian_hessian(self, F, trajs, counts: list[int], meas, y_sd, n_y: int, n_g: int):
        """IPOPT's ``nlp_hess_l`` of :meth:`_build`'s NLP, segment by segment: the same exact Hessian, built
        from its structure.

        The Lagrangian is a sum over segments of a function of one segment's start state and the
        coefficients (its output errors and its end's multipliers) plus terms of constant Hessian (the
        first sample's error, the ridge). Each segment's dense Hessian in (coefficients, start) is one SX
        function, mapped over the segments as the NLP's steps are; a constant sparse matrix sums them
        into the whole Hessian's nonzeros. Written here because CasADi's own Hessian of the mapped graph
        cannot see that structure: the coefficients couple every segment, so it sweeps all of them once
        per colour of the whole problem. ``counts``: each record's number of segments, as :meth:`_build` laid
        out the variables.
        """
        import casadi as ca

        n, n_xi, m_len = F.size1_in(0), F.size1_in(2), int(self.shooting_samples)

        def segment(length):
            xi, s, u, xs = _segment_chain(F, length)
            y = ca.SX.sym("y", len(meas), length)
            lam, sigma = ca.SX.sym("lam", n), ca.SX.sym("sigma")
            err = 0
            for i, x in enumerate(xs):
                err = err + ca.sumsqr((x[meas] - y[:, i]) / ca.DM(y_sd))
            z = ca.vertcat(xi, s)  # the order of the NLP's variables: coefficients first
            hess = ca.triu(ca.hessian(sigma * err / n_y + ca.dot(lam, xs[-1]), z)[0])
            return ca.Function("segment_hess", [xi, s, u, y, lam, sigma], [hess])

        segments: dict[int, Any] = {}  # by length: the full one and a record's shorter last one
        n_w = n_xi + n * sum(counts)
        w, lam_f, lam_g = ca.MX.sym("x", n_w), ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g)
        xi = w[:n_xi]
        diag = np.zeros(n_w)  # the constant part, times lam_f: the ridge and each record's first error
        diag[:n_xi] = 2.0 * float(self.ridge)
        pieces, rows, cols = [], [], []
        at_w, at_g = n_xi, 0
        for tr, n_seg in zip(trajs, counts):
            y = np.asarray(tr.states, float)[:, meas]
            u = np.asarray(tr.inputs, float)
            k_full, rest = divmod(y.shape[0] - 1, m_len)
            s = ca.reshape(w[at_w : at_w + n * n_seg], n, n_seg)
            lam = ca.horzcat(ca.reshape(lam_g[at_g : at_g + n * (n_seg - 1)], n, n_seg - 1), ca.DM.zeros(n, 1))
            diag[at_w + np.asarray(meas, int)] += 2.0 / n_y / np.asarray(y_sd, float) ** 2
            for first, count, length in ((0, k_full, m_len), (k_full, 1 if rest else 0, rest)):
                if not count:
                    continue
                if length not in segments:
                    segments[length] = segment(length)
                h = segments[length]
                a, b = first * m_len, first * m_len + count * length
                out = h.map(count, *map_threads(self.threads, count))(
                    ca.repmat(xi, 1, count),
                    s[:, first : first + count],
                    ca.DM(u[a:b].T),
                    ca.DM(y[1 + a : 1 + b].T),
                    lam[:, first : first + count],
                    ca.repmat(lam_f, 1, count),
                )
                pieces.append(out.nz[:])  # the segments' nonzeros one after the other
                r, c = h.sparsity_out(0).get_triplet()
                for j in range(first, first + count):
                    var = _segment_variables(n_xi, at_w + j * n, n)
                    rows.append(var[r])
                    cols.append(var[c])
            at_w += n * n_seg
            at_g += n * (n_seg - 1)
        rows.append(np.arange(n_w))
        cols.append(np.arange(n_w))
        hess = _sparse_sum((n_w, n_w), ca.vertcat(*pieces, lam_f * ca.DM(diag)), rows, cols)
        return ca.Function(
            "nlp_hess_l",
            [w, ca.MX.sym("p", 0), lam_f, lam_g],
            [hess],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],  # CasADi's names: a compiled library is read by them
        )

    def _constraint_jacobian(self, F, trajs, counts: list[int], n_g: int):
        """IPOPT's ``nlp_jac_g`` of :meth:`_build`'s NLP (continuity ``end_j - s_{j+1} = 0``), segment by segment:
        each segment's end and its dense Jacobian in (coefficients, start) are one SX function mapped over
        the segments, the ``-I`` of the next start a constant (:meth:`_lagrangian_hessian`'s reason)."""
        import casadi as ca

        n, n_xi, m_len = F.size1_in(0), F.size1_in(2), int(self.shooting_samples)
        xi_s, s_s, u_s, xs = _segment_chain(F, m_len)
        seg = ca.Function("segment_jac", [xi_s, s_s, u_s], [xs[-1], ca.jacobian(xs[-1], ca.vertcat(xi_s, s_s))])
        r_loc, c_loc = seg.sparsity_out(1).get_triplet()
        n_w = n_xi + n * sum(counts)
        w = ca.MX.sym("x", n_w)
        xi = w[:n_xi]
        g, pieces, rows, cols = [], [], [], []
        at_w, at_g = n_xi, 0
        for tr, n_seg in zip(trajs, counts):
            u = np.asarray(tr.inputs, float)
            count = n_seg - 1  # segments whose end meets the next start: full ones only
            if count:
                s = ca.reshape(w[at_w : at_w + n * n_seg], n, n_seg)
                ends, jac = seg.map(count, *map_threads(self.threads, count))(
                    ca.repmat(xi, 1, count), s[:, :count], ca.DM(u[: count * m_len].T)
                )
                g.append(ca.vec(ends - s[:, 1:]))
                pieces.append(jac.nz[:])
                for j in range(count):
                    var = _segment_variables(n_xi, at_w + j * n, n)
                    rows.append(at_g + j * n + np.asarray(r_loc))
                    cols.append(var[c_loc])
                rows.append(at_g + np.arange(n * count))
                cols.append(at_w + n + np.arange(n * count))
                pieces.append(ca.MX(ca.DM(-np.ones(n * count))))
            at_w += n * n_seg
            at_g += n * count
        gv = ca.vertcat(*g) if g else ca.MX(0, 1)
        jac_g = _sparse_sum((n_g, n_w), ca.vertcat(*pieces), rows, cols) if rows else ca.MX(n_g, n_w)
        return ca.Function("nlp_jac_g", [w, ca.MX.sym("p", 0)], [gv, jac_g], ["x", "p"], ["g", "jac_g_x"])

    def _run(self, problem, w0, mask, warm: bool = False):
        free = mask.ravel()  # a removed coefficient is fixed at 0; a signed one keeps its sign
        lbx = np.concatenate([np.where(free, problem["coef_lo"], 0.0), problem["lbw"]])
        ubx = np.concatenate([np.where(free, problem["coef_hi"], 0.0), problem["ubw"]])
        x0 = np.clip(w0, lbx, ubx)
        zeros = np.zeros(problem["n_g"])
        solver = problem["solver"]
        cap = getattr(self, "_iter_cap", int(self.max_iter))
        if cap != problem["max_iter"] or warm:  # a warm start: the same NLP, its own limit and barrier
            solver = problem.setdefault("warm_solvers", {}).get((cap, warm))
            if solver is None:
                solver = ca_nlpsol(problem, cap, warm)
                problem["warm_solvers"][(cap, warm)] = solver
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=zeros, ubg=zeros)
        # CasADi turns the signal handler's exception into IPOPT's NonIpopt_Exception_Thrown and returns:
        # raise it again here, so that a signalled fit ends now instead of at the command's watchdog
        check_not_interrupted()
        problem["solver_used"] = solver
        self.solver_status_ = solver.stats().get("return_status", "")
        return np.asarray(sol["x"], float).ravel(), float(sol["f"])

    def _node_vector(self, problem, states):
        """The node variables (segment starts, column by column) of full-state trajectories ``states``."""
        m_len, out = int(self.shooting_samples), []
        for count, x in zip(problem["counts"], states):
            out.append(np.asarray(x, float)[np.arange(count) * m_len].ravel())
        v = np.concatenate(out)
        return np.where(np.isfinite(v), v, problem["w0"][problem["n_xi"] :])

    def _nodes(self, problem, w):
        n, pos, out = problem["n"], problem["n_xi"], []
        for count in problem["counts"]:
            out.append([w[pos + j * n : pos + (j + 1) * n] for j in range(count)])
            pos += count * n
        return out

    # -- results ------------------------------------------------------------------------------
    def _with_coef(self, sur0, coef, latent, trajs, nodes):
        from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict

        data = surrogate_to_dict(sur0)
        data["coefficients"] = np.asarray(coef, float).tolist()
        info = dict(data.get("info") or {})
        info.update(
            {
                "fit": "simulation error (multiple shooting, CasADi + IPOPT)",
                "threshold": self.threshold,
                "latent_states": [sur0.state_names[i] for i in latent],
                "shooting_samples": int(self.shooting_samples),
                "ridge": self.ridge,
                "ipopt_status": getattr(self, "solver_status_", ""),
                "signs": getattr(self, "signs_", None),
            }
        )
        data["info"] = info
        data["training_envelope"] = None
        if self.clip_states and getattr(self, "_problem", None) is not None:
            lo, hi = self._problem["box"]
            names = list(sur0.state_names)
            given = dict(data.get("enforced_bounds") or {})
            for i, name in enumerate(names):
                a, b = given.get(name, [None, None])
                a = lo[i] if a is None else max(a, lo[i])
                b = hi[i] if b is None else min(b, hi[i])
                given[name] = [float(a), float(b)]
            data["enforced_bounds"] = given
            info["clip_states"] = "states kept within the training range widened by node_margin"
        return surrogate_from_dict(data, "simulation-error fit")

    def _simulate_all(self, sur, trajs):
        from sindyc_ev.identification.rollout import rollout, stepper

        step = stepper(sur, self.dt_s, self.substeps)
        out = []
        for r, tr in enumerate(trajs):
            x0 = self._x0_of(r, tr)
            out.append(rollout(step, x0, np.asarray(tr.inputs, float)[:-1]))
        return out

    def simulate_records(self, trajectories) -> list[np.ndarray]:
        """Free runs of the fitted model over ``trajectories``, each from the first fitted initial state
        with its measured part replaced by the record's first sample."""
        from sindyc_ev.identification.rollout import rollout, stepper

        step = stepper(self.surrogate_, self.dt_s, self.substeps)
        out = []
        for tr in trajectories:
            x0 = np.array(self.x0_[0], dtype=float, copy=True)
            first = np.asarray(tr.states[0], float)
            x0[np.isfinite(first)] = first[np.isfinite(first)]
            out.append(rollout(step, x0, np.asarray(tr.inputs, float)[:-1]))
        return out

    def _x0_of(self, r, tr):
        x0 = np.array(tr.states[0], dtype=float, copy=True)
        if getattr(self, "_coarse_x0", None) is not None and getattr(self, "_last_nodes", None) is None:
            return np.asarray(self._coarse_x0[r], float)
        nodes = getattr(self, "_last_nodes", None)
        return x0 if nodes is None else nodes[r][0]

    def _set_latent_info(self, latent):
        names = self.surrogate_.state_names
        allx = np.vstack(self.states_)
        self.surrogate_.info["latent_x0_prior"] = {names[i]: float(np.nanmean(allx[:, i])) for i in latent}
        self.surrogate_.info["latent_scale"] = {names[i]: float(np.nanstd(allx[:, i]) or 1.0) for i in latent}

    def _conditioning(self, sur, trajs, latent) -> dict:
        """Condition number of the output-error Jacobian (active coefficients, latent x0), columns normalised."""
        import casadi as ca

        mask = sur.coef != 0
        F = self._step_function(sur)
        act = np.argwhere(mask)
        n = len(sur.state_names)
        meas = [i for i in range(n) if i not in latent]
        xa = ca.MX.sym("xi", len(act))
        full = [ca.MX(0.0)] * sur.coef.size
        for k, (i, j) in enumerate(act):
            full[int(i) * sur.coef.shape[1] + int(j)] = xa[k]
        xi = ca.vertcat(*full)
        blocks, params = [], [xa]
        for r, tr in enumerate(trajs[:3]):
            z = ca.MX.sym(f"z{r}", len(latent))
            params.append(z)
            x0 = ca.MX(np.asarray(self.states_[r][0], float))
            x0 = ca.vertcat(*[z[latent.index(i)] if i in latent else x0[i] for i in range(n)])
            u = np.asarray(tr.inputs, float)[:-1]
            xs = F.mapaccum("sim", u.shape[0])(x0, u.T, ca.repmat(xi, 1, u.shape[0]))
            blocks.append(ca.vec(xs[meas, :]))
        p = ca.vertcat(*params)
        jac = ca.Function("J", [p], [ca.jacobian(ca.vertcat(*blocks), p)])
        p0 = np.concatenate([sur.coef[mask]] + [np.asarray(self.states_[r][0])[latent] for r in range(len(trajs[:3]))])
        j = np.asarray(jac(p0), float)
        norms = np.linalg.norm(j, axis=0)
        ok = norms > 0
        s = np.linalg.svd(j[:, ok] / norms[ok], compute_uv=False) if ok.any() else np.array([1.0])
        return {
            "condition_number": float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
            "parameters": int(len(act)) + len(latent) * len(trajs[:3]),
            "active_coefficients": int(len(act)),
            "what": "output-error Jacobian of the free run w.r.t. the active coefficients and the latent "
            "initial states (first 3 records), columns normalised",
        }


def _named_terms(hint: dict) -> set:
    """The feature names a ``support`` (state -> terms) or ``signs`` (state -> {term: sign}) names."""
    return {t for terms in hint.values() for t in terms}


def _applicable(explicit, declared, sur):
    """``explicit`` if given, else ``declared`` (a system's hint) when ``sur``'s library holds every term it
    names, else None."""
    if explicit is not None:
        return explicit
    if declared and _named_terms(declared) <= set(sur.feature_names or []):
        return declared
    return None


def _hints_not_applied(system, est, explicit_support: bool) -> list[str]:
    """Notes on a declared ``support`` or ``signs`` (``FitHints``) the fit did not use: the library lacks a term
    they name (a typo, or a library without the system's features)."""
    hints = getattr(system, "fit_hints", None)
    feats = set(est.surrogate_.feature_names or [])
    notes = []
    for what, declared, used in (
        ("support", {} if explicit_support else dict(getattr(hints, "support", None) or {}), est.support_),
        ("signs", dict(getattr(hints, "signs", None) or {}), est.signs_),
    ):
        missing = sorted(_named_terms(declared) - feats)
        if declared and used is None and missing:
            notes.append(
                f"the System's {what} {'were' if what == 'signs' else 'was'} not applied: the library ({est.library}) has no "
                f"{', '.join(map(repr, missing))}"
            )
    return notes


def _check_terms(what: str, name: str, terms, feats) -> None:
    """Refuse the terms of ``signs[name]`` or ``support[name]`` that are not among the library's features ``feats``."""
    unknown = [t for t in terms if t not in feats]
    if unknown:
        raise IdentificationError(
            f"{what}[{name!r}]: {', '.join(map(repr, unknown))} not in the library's features ({', '.join(feats)})"
        )


def _check_signs(signs, learned) -> None:
    """Refuse ``signs`` that name no learned state, sign the constant or give a value other than +1 / -1."""
    if not isinstance(signs, dict):
        raise IdentificationError(f"signs must be a dict state -> {{feature: +1 or -1}}, got {signs!r}")
    for name, terms in signs.items():
        if name not in learned:
            raise IdentificationError(f"signs: {name!r} is not a learned state; choose among {', '.join(learned)}")
        if not isinstance(terms, dict):
            raise IdentificationError(f"signs[{name!r}] must be a dict feature -> +1 or -1, got {terms!r}")
        for term, sign in terms.items():
            if term == "1":
                raise IdentificationError(
                    f"signs[{name!r}]: the constant '1' cannot be signed (it also collects the centring of "
                    "the linear terms); sign the physical terms only"
                )
            if isinstance(sign, bool) or sign not in (1, -1):
                raise IdentificationError(f"signs[{name!r}][{term!r}] must be +1 or -1, got {sign!r}")


def _is_count(v) -> bool:
    """An integer >= 1 (numpy's too; not a bool)."""
    return bool(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1)


#: IPOPT's return statuses of a converged solve.
IPOPT_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: :func:`identify_simulation` adds starts, up to this many in all, while no start's chosen fit has converged.
MAX_STARTS_UNCONVERGED = 4


#: The spread of a multiple-start fit's perturbation of the latent states' first estimate, as a share of
#: each latent state's range over the records (:class:`SimulationErrorSINDyC`'s ``start_seed``).
START_SPREAD = 0.01


def _perturbed(states, latent, seed: int):
    """The latent columns of ``states`` plus Gaussian noise of :data:`START_SPREAD` of their range."""
    rng = np.random.default_rng(seed)
    allx = np.vstack([np.asarray(x, float) for x in states])
    out = []
    for x in states:
        x = np.array(x, float)
        for i in latent:
            span = float(np.nanmax(allx[:, i]) - np.nanmin(allx[:, i])) or 1.0
            x[:, i] += rng.normal(0.0, START_SPREAD * span, x.shape[0])
        out.append(x)
    return out


def ca_nlpsol(problem: dict, max_iter: int, warm: bool = False):
    """The IPOPT solver of ``problem``'s NLP with another iteration limit and, ``warm``, the small initial
    barrier of a refit (:data:`WARM_MU_INIT`); compiled as the problem's (the same code, so the library is
    the cached one)."""
    opts = dict(problem["opts"], **{"ipopt.max_iter": int(max_iter)})
    if warm:
        opts["ipopt.mu_init"] = WARM_MU_INIT
    return _nlpsol(problem["nlp"], opts, bool(problem.get("jit", False)))


#: IPOPT's initial barrier parameter of a refit (:meth:`SimulationErrorSINDyC.refit`), which starts at a
#: solution: on the Cascaded Tanks it converges in 29 iterations where the default 0.1 stopped at the
#: 100-iteration cap (to the minimum that 578 iterations of the default reach).
WARM_MU_INIT = 1e-4


def _nlpsol(nlp: dict, opts: dict, jit: bool):
    """IPOPT on ``nlp``; ``jit``: on its functions compiled and cached (:func:`sindyc_ev.codegen.compiled_nlpsol`)."""
    import casadi as ca

    solver = ca.nlpsol("sim_error", "ipopt", nlp, opts)
    if not jit:
        return solver
    from sindyc_ev.codegen import compiled_nlpsol

    # the structured derivatives (hess_lag, jac_g) stay interpreted: unrolled over a segment's samples, their
    # generated C is very large; the iterates are the interpreted solver's all the same
    kept = tuple(name for name, opt in (("nlp_hess_l", "hess_lag"), ("nlp_jac_g", "jac_g")) if opt in opts)
    return compiled_nlpsol(
        "sim_error",
        "ipopt",
        solver,
        opts,
        error=IdentificationError,
        who="SimulationErrorSINDyC(jit=True)",
        keep_interpreted=kept,
    )


def _segment_chain(F, length: int):
    """SX symbols of one shooting segment (coefficients ``xi``, start ``s``, inputs ``u``, one column per step)
    and its states after each of ``length`` steps of ``F(x, u, xi)``: the segment the structured derivatives
    differentiate (:meth:`SimulationErrorSINDyC._lagrangian_hessian`, ``_constraint_jacobian``)."""
    import casadi as ca

    xi, s, u = ca.SX.sym("xi", F.size1_in(2)), ca.SX.sym("s", F.size1_in(0)), ca.SX.sym("u", F.size1_in(1), length)
    xs, x = [], s
    for i in range(length):
        x = F(x, u[:, i], xi)
        xs.append(x)
    return xi, s, u, xs


def _segment_variables(n_xi: int, start: int, n: int) -> np.ndarray:
    """The NLP's variable indices of a segment's local (coefficients, start) order: the coefficients first, then
    the ``n`` start states at ``start``."""
    return np.concatenate([np.arange(n_xi), start + np.arange(n)])


def _sparse_sum(shape: tuple[int, int], values, rows: list, cols: list):
    """The sparse MX matrix of ``shape`` whose entry (i, j) sums the ``values`` (an MX column) placed at
    ``(rows, cols)`` (lists of index arrays, concatenated): a constant sparse matrix times ``values``."""
    import casadi as ca
    import scipy.sparse as sps

    r, c = np.concatenate(rows), np.concatenate(cols)
    pattern = sps.csc_matrix((np.ones(r.size), (r, c)), shape=shape)
    pattern.sum_duplicates()
    pattern.sort_indices()
    index = sps.csc_matrix((np.arange(1.0, pattern.nnz + 1), pattern.indices, pattern.indptr), shape=shape)
    to_nz = np.asarray(index[r, c]).ravel().astype(int) - 1  # each value's place among the nonzeros
    total = sps.csc_matrix((np.ones(r.size), (to_nz, np.arange(r.size))), shape=(pattern.nnz, r.size))
    total_sp = ca.Sparsity(int(total.shape[0]), int(total.shape[1]), total.indptr.tolist(), total.indices.tolist())
    total_dm = ca.DM(total_sp, total.data)
    sp = ca.Sparsity(int(shape[0]), int(shape[1]), pattern.indptr.tolist(), pattern.indices.tolist())
    return ca.MX(sp, ca.mtimes(total_dm, values))


def _coarsen(tr, k: int):
    """Every k-th sample of a record, the inputs averaged over the k samples each coarse step holds."""
    n = ((tr.time_s.size - 1) // k) * k + 1
    u = np.asarray(tr.inputs, float)
    u_c = np.vstack([u[: n - 1].reshape(-1, k, u.shape[1]).mean(axis=1), u[n - 1][None]])
    return tr.replace(time_s=tr.time_s[:n:k], states=np.asarray(tr.states)[:n:k], inputs=u_c)


def _with_dt(sur, dt_s: float):
    """A copy of a continuous-time surrogate that steps ``dt_s`` (its equations unchanged)."""
    from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict

    data = surrogate_to_dict(sur)
    data["dt_s"] = float(dt_s)
    return surrogate_from_dict(data, "simulation-error fit")


def _validation_runs(est, dataset, n_init: int) -> dict:
    """Free-run metrics of ``est`` on the validation records, each with ``simulated_from`` (what its run
    started from).

    A block carved from the end of a training record is scored on its own samples only, but simulated
    from the first ``n_init`` samples of that record (the latent states estimated on them, as on a test
    log given with ``--test``) through the training part into the block: the horizon is the whole
    record's, as such a test record's is. Started at the block itself (from the fitted simulation's
    state), a slowly unstable model (an eigenvalue of +0.13 /s on EMPS) looks as good as a stable one
    over a 5-s block and then drifts off over a test record. A record that continues none is started from its first ``n_init``.
    """
    from sindyc_ev.identification.datasets import continued_record, joined
    from sindyc_ev.identification.evaluation import free_run, output_metrics

    sur = est.surrogate_
    outs = list(est.output_names_)
    idx = [sur.state_names.index(n) for n in outs]
    units = [sur.state_units[i] for i in idx]
    res = {}
    for name, tr in dataset.validation:
        i = continued_record(name, tr, dataset.train, dataset.dt_s)
        if i is None:
            x_hat = free_run(sur, tr, n_init=n_init)
            res[name] = output_metrics(np.asarray(tr.states)[:, idx], x_hat[:, idx], outs, units, n_init=n_init)
            res[name]["simulated_from"] = f"its own first {n_init} samples"
            continue
        tname, before = dataset.train[i]
        x_hat = free_run(sur, joined(before, tr), n_init=n_init)[before.time_s.size :]
        res[name] = output_metrics(np.asarray(tr.states)[:, idx], x_hat[:, idx], outs, units, n_init=0)
        res[name]["simulated_from"] = f"the first {n_init} samples of training record {tname}"
    return res


def _score(metrics: dict) -> float:
    """Selection score: mean over records and outputs of the free-run NRMSE (inf when one diverges)."""
    vals = [v for m in metrics.values() for v in m["nrmse_pct"].values()]
    return float(np.mean(vals)) if vals and np.all(np.isfinite(vals)) else float("inf")


def identify_simulation(
    dataset,
    *,
    library: str = "poly2",
    thresholds=DEFAULT_SIM_THRESHOLDS,
    n_init: int = 5,
    shooting_samples: int = 20,
    substeps: int = 2,
    inputs_linear: bool = False,
    selection_tolerance: float = 0.05,
    fit_every: int | None = None,
    support=None,
    jit: bool = False,
    starts: int = 1,
    max_starts: int = MAX_STARTS_UNCONVERGED,
    threads: int | None = None,
    progress: bool = False,
):
    """Sweep thresholds of :class:`SimulationErrorSINDyC` on ``dataset.train``, choose on the free run of
    ``dataset.validation`` (the sparsest within ``selection_tolerance`` of the best), return ``(est, report)``.

    ``n_init`` samples start each validation run: a block carved from a training record is simulated from
    that record's first ``n_init`` (through the record), another record from its own. The report holds
    the ``sweep`` (threshold, active terms, validation free-run NRMSE in %, status, ``ipopt_status``: IPOPT's
    return status of that fit), the chosen ``threshold``, the validation ``free_run`` metrics, what was
    estimated and the ``conditioning``.
    ``jit``: the NLPs on compiled, cached functions (:class:`SimulationErrorSINDyC`), the same numbers;
    ``threads``: the NLPs' segments on that many threads (None: every usable core), the same numbers.
    ``starts``: the sweep from that many starts (the first from the latent estimate as it is, the others
    perturbed, ``start_seed`` 1, 2, ...): the output-error NLP is not convex and its minimum can hang on
    rounding; the start whose chosen model scores best on the validation free run is kept (``starts`` in
    the report lists each one's). While no start's chosen fit has converged (its IPOPT solve stopped at its
    iteration limit or failed: the model is where the solver stopped), further starts are added, up to
    ``max_starts`` in all (``extra_starts`` in the report says so). ``progress``: a bar over
    the sweep's fits (each an IPOPT solve, seconds to minutes), with the last fit's threshold, terms and
    validation figure.
    """
    from tqdm.auto import tqdm

    from sindyc_ev.identification.selection import SweepPoint, select

    if not _is_count(starts):
        raise IdentificationError(f"starts must be an integer >= 1, got {starts!r}")
    if not _is_count(max_starts):
        raise IdentificationError(f"max_starts must be an integer >= 1, got {max_starts!r}")
    train = dataset.trajectories("train")
    if fit_every is None:
        fit_every = auto_fit_every(train)

    t_total = time.perf_counter()
    spent = {"sweep_fit_s": 0.0, "sweep_validation_s": 0.0}
    bar = tqdm(
        total=int(starts) * len(tuple(thresholds)),
        desc=f"simulation-error sweep ({library})",
        unit="fit",
        disable=not progress,
        leave=False,
        mininterval=0,  # each update is a whole IPOPT fit: every one is shown (tqdm's rate limit skipped fast ones)
        miniters=1,
    )

    def one_start(seed):
        fits, sweep, runs = [], [], []
        prev = None
        for thr in sorted(float(t) for t in thresholds):
            t_fit = time.perf_counter()
            est = SimulationErrorSINDyC(
                library=library,
                threshold=thr,
                dt_s=dataset.dt_s,
                shooting_samples=shooting_samples,
                substeps=substeps,
                inputs_linear=inputs_linear,
                fit_every=int(fit_every),
                support=support,
                start_seed=seed,
                jit=jit,
                threads=threads,
            ).fit(train, system=dataset.system, init=prev)
            t_val = time.perf_counter()
            spent["sweep_fit_s"] += t_val - t_fit
            val = _validation_runs(est, dataset, n_init)
            spent["sweep_validation_s"] += time.perf_counter() - t_val
            score = _score(val)
            status = "ok" if np.isfinite(score) else "diverged in the validation free run"
            sweep.append(SweepPoint(thr, int(np.count_nonzero(est.coef_)), score, status))
            bar.set_postfix_str(
                f"threshold {thr:g}: {sweep[-1].complexity} terms, validation {score:.3g} %", refresh=False
            )
            bar.update(1)  # shows the count and that postfix together
            fits.append(est)
            runs.append(val)
            prev = est
        pick = select([p.validation_window_nrmse for p in sweep], [p.complexity for p in sweep], selection_tolerance)
        return fits, sweep, runs, pick

    try:
        tried = [one_start(None if k == 0 else k) for k in range(int(starts))]
        while len(tried) < int(max_starts) and not any(t[0][t[3]].solver_status_ in IPOPT_CONVERGED for t in tried):
            bar.total += len(tuple(thresholds))
            bar.refresh()
            tried.append(one_start(len(tried)))
    finally:
        bar.close()
    scores = [t[1][t[3]].validation_window_nrmse for t in tried]
    best = int(np.argmin([sc if np.isfinite(sc) else np.inf for sc in scores]))
    fits, sweep, runs, chosen = tried[best]
    est = fits[chosen]
    est.sweep_, est.threshold_ = sweep, sweep[chosen].threshold
    report = {
        "fit": "simulation error",
        "library": library,
        "threshold": est.threshold_,
        "support": getattr(est, "support_", None) or "every term of the library",
        "signs": getattr(est, "signs_", None) or "none",
        "sweep": [
            {
                "threshold": p.threshold,
                "complexity": p.complexity,
                "validation_free_run_nrmse_pct": p.validation_window_nrmse,
                "status": p.status,
                "ipopt_status": f.solver_status_,
            }
            for p, f in zip(sweep, fits)
        ],
        "validation_free_run": runs[chosen],
        "latent_states": list(est.latent_state_names_),
        "outputs": list(est.output_names_),
        "conditioning": est.conditioning_,
        "estimated": {
            "coefficients": int(np.count_nonzero(est.coef_)),
            "initial_states": {n: [float(x[i]) for x in est.x0_] for i, n in enumerate(est.surrogate_.state_names)},
        },
        "ipopt_status": est.solver_status_,
        "objective": est.objective_,
        "fit_every": int(fit_every),
        "grid": "fitted on every sample"
        if int(fit_every) == 1
        else f"fitted on every {int(fit_every)}-th sample (inputs averaged over each coarse step), simulated "
        "and scored at the records' own step",
        "selection": "the free-run NRMSE on the validation records (mean over records and outputs; a block "
        "carved from a training record simulated from that record's first n_init samples)",
        "timing": {"total_s": time.perf_counter() - t_total, "fit_s": spent["sweep_fit_s"], **spent},
    }
    if getattr(est, "rescaled_features_", None):
        report["rescaled_features"] = est.rescaled_features_
    unused = _hints_not_applied(dataset.system, est, explicit_support=support is not None)
    if unused:
        report["hints_not_applied"] = unused
    if len(tried) > int(starts):
        report["extra_starts"] = (
            f"{len(tried) - int(starts)} start(s) added to the {int(starts)} asked for: no start's chosen fit "
            f"had converged (at most {int(max_starts)} in all)"
        )
    if len(tried) > 1:
        report["starts"] = [
            {
                "start": k,
                "start_seed": None if k == 0 else k,
                "threshold": t[1][t[3]].threshold,
                "terms": t[1][t[3]].complexity,
                "validation_free_run_nrmse_pct": t[1][t[3]].validation_window_nrmse,
                "ipopt_status": [f.solver_status_ for f in t[0]],
            }
            for k, t in enumerate(tried)
        ]
        report["start_chosen"] = best
    return est, report
