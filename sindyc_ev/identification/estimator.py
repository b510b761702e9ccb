"""SINDyC estimator (scikit-learn contract) built on pysindy 2.1.0, for any system.

Pipeline of :meth:`SINDyCEstimator.fit` (each step a function of
:mod:`.pairing`, :mod:`.libraries` or :mod:`.selection`):

1. **Check the data**: finite, uniformly sampled at ``dt_s``, every input and
   state varies, enough samples for the library, library of full rank
   (otherwise :class:`IdentificationError` naming the weak input).
2. **Known physics from the system**: states with known kinematics (the EV's
   ``ds/dt = v``) are not learned; states the dynamics do not depend on are not
   in the library; pairs in the system's exclusion region (the EV's standstill:
   its ``tanh(v / 0.5)`` smoothing is no low-degree polynomial) are left out of
   the equations it names, the other equations use every pair (two pysindy fits
   on the two sample sets, combined row-wise). A fit on plain arrays, or with
   ``known_kinematics=False``, learns every state.
3. **Pair samples with zero-order-hold inputs** (:func:`~.pairing.pair_samples`):
   continuous kind, the rate ``(x[k+1] − x[k]) / dt`` with the midpoint state;
   discrete kind, the increment with ``x[k]`` (pysindy's ``DiscreteSINDy`` with
   ``x_next`` = the scaled increment, so the identity part is not thresholded).
4. **Scale**: states centred and divided by their standard deviation, inputs
   divided by theirs, each target divided by its own. An STLSQ threshold then
   means "drop terms contributing less than this share of a target's spread per
   unit-variance feature", the same for every equation. In raw SI units the EV's
   SOC coefficients are ~1e-9 and its force ones ~1e-4, below any usable
   threshold (``scale=False`` shows it; an all-zero equation raises an error that
   says so). A pysindy library that is not polynomial (Fourier) sees the
   variables unscaled (``scale="auto"``): scaling would change its function space.
5. **Sweep** the threshold (pysindy's ``STLSQ`` on the QR-reduced regression,
   :mod:`.selection`; any pysindy optimizer may be passed instead); each
   candidate is rolled out on the validation trajectories over ``window_s``
   windows (the controller's horizon, re-initialised from the true state); the
   selected model is the sparsest within ``selection_tolerance`` of the best, and
   it is refitted with pysindy's ``SINDy`` / ``DiscreteSINDy`` on the full data.

Examples
--------
Lotka–Volterra with control from plain arrays, as pysindy takes them:

>>> import numpy as np
>>> from sindyc_ev.systems.lotka_volterra import lotka_volterra, kaiser_forcing
>>> from sindyc_ev.simulation import simulate
>>> lv = lotka_volterra()
>>> t = np.arange(0.0, 100.0, 0.1)
>>> tr = simulate(lv, t, lv.default_x0(), inputs=kaiser_forcing(t)[:, None])
>>> from sindyc_ev.identification import SINDyCEstimator
>>> est = SINDyCEstimator(library="poly2", dt_s=0.1, thresholds=(1e-3,)).fit(
...     tr.states, u=tr.inputs, t=0.1, feature_names=["prey", "predator", "u"])
>>> est.surrogate_.state_names, est.learned_state_names_
(('prey', 'predator'), ('prey', 'predator'))
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pysindy as ps
from sklearn.base import BaseEstimator
from tqdm.auto import tqdm

from sindyc_ev.errors import IdentificationError, NoValidModelError
from sindyc_ev.identification.baselines import learned_states
from sindyc_ev.identification.libraries import LIBRARIES, SPEC_GRAMMAR, LibraryPlan, is_library_spec, library_label
from sindyc_ev.identification.pairing import (
    DERIVATIVES,
    INPUT_HINT,
    as_trajectories,
    block_means,
    check_excitation,
    check_trajectory,
    pair_samples,
    scaling,
)
from sindyc_ev.identification.selection import (
    DEFAULT_THRESHOLDS,
    SweepPoint,
    make_optimizer,
    reduce_group,
    select,
    sweep_coefficients,
)
from sindyc_ev.identification.surrogate import Surrogate, training_envelope
from sindyc_ev.system import BaseSystem, Exclusion

__all__ = ["SINDyCEstimator", "LIBRARIES", "DEFAULT_THRESHOLDS", "SweepPoint", "DataSystem"]


def _check_time_argument(t) -> None:
    """``fit(x, t, u)`` as in pysindy: a second positional argument of trajectories was the
    validation data of the earlier ``fit(x, validation)``; refuse it with the fix."""
    from sindyc_ev.simulation import Trajectory

    if isinstance(t, Trajectory) or (isinstance(t, (list, tuple)) and any(isinstance(e, Trajectory) for e in t)):
        raise IdentificationError(
            "fit(x, t, u): the second argument is the sample time; pass validation trajectories as validation=..."
        )


class DataSystem(BaseSystem):
    """The metadata of a system known only from its data (names, no equations).

    Parameters
    ----------
    name : str
    state_names, input_names : sequence of str
    """

    def __init__(self, name, state_names, input_names, units=None):
        units = units or {}
        self._init_metadata(
            name, [(n, units.get(n, "")) for n in state_names], [(n, units.get(n, "")) for n in input_names]
        )

    def _numeric(self, xs, us):
        raise IdentificationError(f"{self.name} is known only from data; it has no equations")

    _symbolic = _numeric


class _StackedSINDy:
    """pysindy models fitted on different samples, each providing some equations.

    With an exclusion region (the EV's standstill) some equations leave pairs out while
    the others use every pair, so two ``SINDy`` fits of the same library on two sample
    sets are made; STLSQ thresholds and regresses each target on its own, so the rows
    taken from each fit are exactly the fit of those equations alone. ``predict``,
    ``coefficients`` and ``equations`` combine the rows.
    """

    def __init__(self, parts, n_rows):
        self.parts = parts  # list of (rows, fitted pysindy model)
        self.n_rows = n_rows

    def coefficients(self):
        coef = None
        for rows, model in self.parts:
            c = np.asarray(model.coefficients(), dtype=float)
            if coef is None:
                coef = np.zeros((self.n_rows, c.shape[1]))
            coef[rows] = c[rows]
        return coef

    def predict(self, x, u=None):
        out = None
        for rows, model in self.parts:
            p = np.asarray(model.predict(x, u=u), dtype=float)
            if out is None:
                out = np.zeros(p.shape)
            out[..., rows] = p[..., rows]
        return out

    def equations(self, precision=3):
        eqs = [None] * self.n_rows
        for rows, model in self.parts:
            e = model.equations(precision)
            for r in rows:
                eqs[r] = e[r]
        return eqs


class _RegressionModel:
    """The equations of a fit made with pysindy's optimizer on block (weak-form) regressions, which
    pysindy's ``SINDy.fit`` cannot take: the same ``coefficients``, ``predict`` and ``equations``."""

    def __init__(self, coef, library, feature_names):
        self.coef = np.asarray(coef, dtype=float)
        self.library = library
        self.feature_names = list(feature_names)

    def coefficients(self):
        return self.coef

    def predict(self, x, u=None):
        q = np.hstack([np.atleast_2d(x), np.atleast_2d(u)]) if u is not None else np.atleast_2d(x)
        return np.asarray(self.library.transform(q)) @ self.coef.T

    def equations(self, precision=3):
        return [
            " + ".join(f"{c:.{precision}f} {n}" for c, n in zip(row, self.feature_names) if c != 0) or "0"
            for row in self.coef
        ]


def _bagged_models(regressions, models, seed, n_rows, n_features, opt) -> np.ndarray:
    """Coefficients (len(models), n_rows, n_features) of bootstrap models ``models`` (one worker's share)."""
    optimizer, threshold, alpha, max_iter = opt
    out = np.zeros((len(models), n_rows, n_features))
    for m, i in enumerate(models):
        rng = np.random.default_rng([int(seed), int(i)])
        for rows, theta, y in regressions:
            idx = rng.integers(0, theta.shape[0], theta.shape[0])
            g = reduce_group(rows, theta[idx], y[idx], None, optimizer is None)
            out[m] = (
                out[m]
                + sweep_coefficients(
                    [g], [threshold], n_rows, n_features, optimizer=optimizer, alpha=alpha, max_iter=max_iter
                )[0]
            )
    return out


def _score_chunk(members, val_items, window_s, selection) -> list[float]:
    """One worker's share of the sweep's validation scores (module level: pickled for joblib / Dask)."""
    from sindyc_ev.identification.candidates import score_candidates

    return score_candidates(members, val_items, window_s=window_s, selection=selection)


def _monomial_label(mono: dict) -> str:
    """``{"v_mps": 2, "f_acc_n": 1}`` -> ``"f_acc_n v_mps^2"`` (``"1"`` for the constant)."""
    return " ".join(f"{v}^{p}" if p != 1 else v for v, p in sorted(mono.items())) or "1"


class SINDyCEstimator(BaseEstimator):
    """Sparse identification of a controlled system (pysindy), with threshold selection by rollout.

    Parameters
    ----------
    library : str or pysindy feature library, default="poly2"
        A name of :data:`~.libraries.LIBRARIES` — ``"linear"`` (the QP controller's
        model), ``"poly2"``, ``"poly3"`` (polynomials over scaled library states and
        inputs, cross terms such as F·v included), ``"physics"`` (degree 2 plus the
        product features the system declares), ``"linear+features"``, a spec such as
        ``"poly2+fourier2"`` (:func:`~.libraries.parse_library`) — or any pysindy
        ``BaseFeatureLibrary``.
    optimizer : pysindy optimizer, optional
        Default: ``STLSQ(threshold, alpha, max_iter)`` swept over ``thresholds``. A
        given optimizer is swept over ``thresholds`` if it has a ``threshold``
        parameter, otherwise fitted once.
    kind : {"continuous", "discrete"}, default="continuous"
        ``pysindy.SINDy`` on midpoint-paired rates or ``pysindy.DiscreteSINDy``
        on one-step increments at ``dt_s``.
    inputs_linear : bool, default=False
        Keep inputs linear (``GeneralizedLibrary`` of a state polynomial and a
        linear input library; no F·v terms).
    thresholds : sequence of float, default=DEFAULT_THRESHOLDS
        Thresholds swept; one value means no sweep.
    alpha : float, default=1e-8
        STLSQ ridge regularisation (scaled coordinates).
    max_iter : int, default=20
        STLSQ iterations.
    scale : bool or "auto", default="auto"
        Scale states, inputs and targets (see the module docstring); ``"auto"``:
        all of them for the registered (polynomial) libraries, only the targets for
        a user's pysindy library.
    dt_s : float, default=1.0
        Sample interval of the data and step of rollouts (the controller's dt).
    window_s : float, default=20.0
        Window of the selection rollouts.
    substeps : int, default=2
        RK4 sub-steps per ``dt_s`` in rollouts of a continuous surrogate.
    selection_tolerance : float, default=0.05
        Pick the sparsest model within this relative margin of the best validation error.
    known_kinematics : bool, default=True
        Use the system's known physics: its kinematic states are not learned and its
        ignorable states are not in the library. ``False`` learns every state like the
        others (and puts it in the library).
    exclusion : "auto", Exclusion or None, default="auto"
        Pairs left out of some equations: ``"auto"`` the system's declaration (the EV:
        ``v < 2 m/s`` out of the speed equation), ``None`` none.
    derivative : {"midpoint", "weak", "auto", "data", "smoothed", "savgol", "kalman"}, default="midpoint"
        How the regression targets are formed (:mod:`.pairing`): the held-input midpoint pairs;
        their weak (integral) form over ``weak_window_s`` windows, which averages measurement
        noise and stays exact for the midpoint discretisation (continuous kind); or a rate
        estimated at each sample by pysindy's ``SmoothedFiniteDifference`` / ``SINDyDerivative``.
        ``"auto"`` fits ``"midpoint"`` and ``"weak"`` and keeps the one with the lower validation
        score (``derivative_``, ``derivative_scores_``): about twice the fit time. ``"data"`` decides
        from a noise estimate of the training states (:func:`~.noise.choose_derivative`: ``"weak"``
        when a learned state is noisy, else ``"midpoint"``; ``derivative_``, ``derivative_choice_``),
        the default of :func:`~.pipeline.identify` and ``sindyc-ev identify``.
    weak_window_s : float or dict, default=10.0
        Window of ``derivative="weak"``, one value or ``{state: seconds}`` (states not named: one
        step, the plain midpoint pairs).
    selection : {"window", "window+full", "full"}, default="window"
        Validation score of a candidate (threshold): the mean over learned states of the pooled
        ``window_s``-window NRMSE; ``"window+full"``: of the average of the window NRMSE and the
        NRMSE of a free run over each whole validation trajectory (per-trajectory means), which
        weighs long horizons (slow states such as SOC). Measured on noisy EV data it did not
        choose better models for the FTP-75 test set (``docs/identification.md``), so it is an
        option, not the default. ``"full"``: the free-run NRMSE alone (per-trajectory mean), the
        simulation error the nonlinear-identification benchmarks score (``identify --csv``'s default).
    shifts : dict state -> str, optional
        Known shifts of delay coordinates (``kind="discrete"`` only; :mod:`.lags`): ``{state:
        source}`` is ``state[k+1] = source[k]``, exact in the surrogate and not learned (pysindy's
        regression target of such a state is discarded).
    allow_ill_conditioned : bool, default=False
        Fit a library that is rank-deficient on the training data (a term a linear combination of
        the others) instead of refusing it; the condition number is kept in ``warnings_``.
    n_jobs : int, default=1
        Worker processes (joblib, loky) that score the sweep's candidates; -1: all cores. The
        candidates are split into contiguous chunks, each rolled out as one stack: the same numbers
        for any ``n_jobs`` (and on a Dask cluster, ``fit(..., client=...)``).

    Attributes
    ----------
    surrogate_ : Surrogate
        The selected model, as plain numbers, on the system's full state.
    model_ : pysindy.SINDy or pysindy.DiscreteSINDy
        The selected pysindy model (on scaled data, one equation per library state);
        with an exclusion region, a row-wise combination of two such fits with the
        same ``predict(x, u=...)``, ``coefficients()`` and ``equations()``.
    threshold_ : float
    sweep_ : list of SweepPoint
    coef_ : ndarray of shape (n_learned, n_features)
    feature_names_ : list of str
    powers_, offsets_ : ndarray of shape (n_features, n_library_states + n_inputs)
        Polynomial powers and factor shifts of the features (None for a library with no
        closed form).
    learned_state_names_, library_state_names_, input_names_ : tuple of str
    system_ : BaseSystem
        The system the data came from (or :class:`DataSystem` for plain arrays).
    x_center_, x_scale_, u_scale_, y_scale_ : ndarray
    model_name_ : str
    params_ : object
        Parameters of the system (``EVParams`` for the EV models).
    params_source_ : str
    n_samples_ : int
        Training pairs used (after the exclusion region).
    n_samples_by_state_ : dict
        Training pairs used by each learned state's equation.
    n_excluded_ : int
        Pairs left out by the exclusion region.
    zero_features_ : list of str
        Library terms that are identically zero in the data (e.g. F_acc·F_brake).
    fit_time_s_ : float
    timing_ : dict
        Seconds of the fit's phases: ``pairing_s``, ``library_s`` (scaling, Θ, rank check),
        ``sweep_fit_s`` (STLSQ at every threshold), ``sweep_score_s`` (validation rollouts of the
        candidates), ``refit_s``.
    sweep_refit_max_diff_ : float
        Largest difference between the sweep's coefficients and the full-data pysindy refit.
    selection_data_ : {"training", "validation"}
    derivative_ : str
        The regression targets used (``"auto"`` and ``"data"`` resolved).
    derivative_choice_ : dict
        With ``derivative="data"``: the noise estimate and the decision (:func:`~.noise.choose_derivative`).
    warnings_ : list of dict
        What was fitted knowingly against a check (``allow_ill_conditioned``): ``{"what",
        "condition_number", "message"}``.
    """

    def __init__(
        self,
        library="poly2",
        optimizer=None,
        kind="continuous",
        inputs_linear=False,
        thresholds=DEFAULT_THRESHOLDS,
        alpha=1e-8,
        max_iter=20,
        scale="auto",
        dt_s=1.0,
        window_s=20.0,
        substeps=2,
        selection_tolerance=0.05,
        known_kinematics=True,
        exclusion="auto",
        derivative="midpoint",
        weak_window_s=10.0,
        selection="window",
        shifts=None,
        allow_ill_conditioned=False,
        n_jobs=1,
    ):
        self.library = library
        self.optimizer = optimizer
        self.kind = kind
        self.inputs_linear = inputs_linear
        self.thresholds = thresholds
        self.alpha = alpha
        self.max_iter = max_iter
        self.scale = scale
        self.dt_s = dt_s
        self.window_s = window_s
        self.substeps = substeps
        self.selection_tolerance = selection_tolerance
        self.known_kinematics = known_kinematics
        self.exclusion = exclusion
        self.derivative = derivative
        self.weak_window_s = weak_window_s
        self.selection = selection
        self.shifts = shifts
        self.allow_ill_conditioned = allow_ill_conditioned
        self.n_jobs = n_jobs

    # -- checks -------------------------------------------------------------------------------
    def _check_params(self) -> np.ndarray:
        if isinstance(self.library, str) and not is_library_spec(self.library):
            raise IdentificationError(
                f"library must be one of {list(LIBRARIES.names())}, a library spec ({SPEC_GRAMMAR}) or a pysindy "
                f"feature library, got {self.library!r}"
            )
        if self.kind not in ("continuous", "discrete"):
            raise IdentificationError(f"kind must be 'continuous' or 'discrete', got {self.kind!r}")
        th = np.atleast_1d(np.asarray(self.thresholds, dtype=float))
        if th.size == 0 or np.any(~np.isfinite(th)) or np.any(th < 0):
            raise IdentificationError(f"thresholds must be finite and >= 0, got {self.thresholds!r}")
        if not (isinstance(self.dt_s, (int, float)) and np.isfinite(self.dt_s) and self.dt_s > 0):
            raise IdentificationError(f"dt_s must be > 0, got {self.dt_s!r}")
        if self.scale not in (True, False, "auto"):
            raise IdentificationError(f"scale must be True, False or 'auto', got {self.scale!r}")
        if not (self.exclusion in ("auto", None) or isinstance(self.exclusion, Exclusion)):
            raise IdentificationError(f"exclusion must be 'auto', None or an Exclusion, got {self.exclusion!r}")
        if self.selection not in ("window+full", "window", "full"):
            raise IdentificationError(f"selection must be 'window', 'window+full' or 'full', got {self.selection!r}")
        if self.derivative not in DERIVATIVES + ("auto", "data"):
            raise IdentificationError(
                f"derivative must be one of {', '.join(DERIVATIVES + ('auto', 'data'))}, got {self.derivative!r}"
            )
        if self.derivative in ("weak", "auto", "data"):
            if self.kind != "continuous" and self.derivative != "data":
                raise IdentificationError(
                    "derivative='weak' is the integral form of a continuous model; use kind='continuous'"
                )
            windows = self.weak_window_s.values() if isinstance(self.weak_window_s, dict) else [self.weak_window_s]
            if not all(isinstance(w, (int, float)) and np.isfinite(w) and w > 0 for w in windows):
                raise IdentificationError(f"weak_window_s must be > 0 seconds, got {self.weak_window_s!r}")
        if self.shifts and self.kind != "discrete":
            raise IdentificationError("shifts (delay coordinates) need kind='discrete'")
        if self.optimizer is not None and not hasattr(self.optimizer, "fit"):
            raise IdentificationError(f"optimizer must be a pysindy optimizer, got {self.optimizer!r}")
        return th if self.optimizer is None or "threshold" in self.optimizer.get_params() else th[:1]

    # -- the system behind the data -----------------------------------------------------------
    def _resolve_system(self, train, system, params):
        """The system of the data, and its parameters (EV: from the metadata, as saved)."""
        first = train[0]
        names = {t.model_name for t in train}
        if len(names) != 1:
            raise IdentificationError(f"all trajectories must come from one system, got {sorted(names)}")
        if system is None:
            from sindyc_ev.systems import SYSTEMS, make_system

            name = first.model_name
            if name in SYSTEMS:
                meta = first.metadata.get("params")
                p = params if params is not None else meta
                self.params_source_ = (
                    "argument" if params is not None else "metadata" if meta else "the system's defaults"
                )
                system = make_system(name, p or None)
            else:
                system = DataSystem(name, first.state_names, first.input_names)
                self.params_source_ = "none (data only)"
        else:
            if params is not None:
                system = system.replace_params(params)
                self.params_source_ = "argument"
            else:
                self.params_source_ = "system"
        if tuple(first.input_names) != tuple(system.input_names):
            raise IdentificationError(
                f"the data's inputs {first.input_names} are not the inputs {system.input_names} of {system.name}"
            )
        return system

    def _physics(self, system):
        """(learned states, library states, exclusion, excluded library rows)."""
        names = tuple(system.state_names)
        learned = learned_states(system, self.known_kinematics)
        shifts = dict(self.shifts or {})
        bad = [n for n in shifts if n not in names]
        if bad:
            raise IdentificationError(f"shifts name {bad}, which are not states of {names}")
        learned = tuple(n for n in learned if n not in shifts)
        library = (
            tuple(n for n in names if n in learned or n not in system.ignorable) if self.known_kinematics else names
        )
        excl = system.fit_hints.exclusion if self.exclusion == "auto" else self.exclusion
        rows = []
        if excl is not None:
            if excl.state not in names:
                raise IdentificationError(f"exclusion state {excl.state!r} is not a state of {names}")
            bad = [n for n in excl.equations if n not in learned]
            if bad:
                raise IdentificationError(
                    f"exclusion equations {bad} are not learned states {learned}; give names from them"
                )
            rows = [library.index(n) for n in (excl.equations or learned)]
        return learned, library, excl, rows

    def _library_plan(self, variables, n_states: int, hints) -> LibraryPlan:
        """The library's plan over ``variables`` (the library states first, ``n_states`` of them, then the inputs)
        with the system's :class:`~sindyc_ev.system.FitHints` ``hints`` (None: none)."""
        return LibraryPlan(
            self.library,
            variables,
            n_states,
            inputs_linear=self.inputs_linear,
            product_features=getattr(hints, "product_features", ()),
            optional_features=getattr(hints, "optional_features", None),
        )

    def library_feature_names(self, system) -> list[str]:
        """The names of this estimator's library over ``system``'s library states and inputs, known before any
        data: what a ``support`` or ``signs`` may name, so that a wrong name is refused before a fit starts (a fit
        can still drop a feature that is identically zero on its data; its own names are ``feature_names_``)."""
        _, library_states, _, _ = self._physics(system)
        variables = list(library_states) + list(system.input_names)
        plan = self._library_plan(variables, len(library_states), getattr(system, "fit_hints", None))
        ones = np.ones((2, len(variables)))  # (the names do not depend on the data; fit() only counts the terms)
        lib = plan.build(np.zeros(len(variables)), np.ones(len(variables))).fit(ones)
        return list(lib.get_feature_names(variables))

    # -- fit ----------------------------------------------------------------------------------
    def fit(
        self,
        x,
        t=None,
        u=None,
        *,
        validation=None,
        feature_names=None,
        system=None,
        params=None,
        validation_u=None,
        validation_t=None,
        progress: bool = False,
        client=None,
    ):
        """Fit on training data; select the threshold on ``validation``.

        Parameters
        ----------
        x : Trajectory, list of Trajectory, array (n_samples, n_states) or list of arrays
            Training data (full states; ZOH inputs), at ``dt_s``.
        t, u : optional
            For array data, as pysindy's ``fit(x, t, u=...)``: the sample time (or times) and
            the inputs (row k applies on [t_k, t_{k+1})). Trajectories carry their own.
        validation : Trajectory, list of Trajectory, arrays, optional
            Selection data; default: the training data (recorded in ``selection_data_``) —
            pass separate trajectories for an honest choice.
        feature_names : list of str, optional
            For array data: the state then input names.
        system : BaseSystem, optional
            The system the data come from (its names, known physics, bounds, hints);
            default: the registered system named by the trajectories, else none.
        params : optional
            Parameters of the system (default: the trajectories' metadata, as saved).
        validation_u, validation_t : optional
            Inputs and times of array validation data.
        progress : bool, default=False
            Show a progress bar over the threshold sweep.
        client : distributed.Client, optional
            Score the sweep's candidates on this Dask cluster (wins over ``n_jobs``).

        Returns
        -------
        self
        """
        t_start = time.perf_counter()
        _check_time_argument(t)
        thresholds = self._check_params()
        from sindyc_ev.parallel import check_jobs

        check_jobs(self.n_jobs, "n_jobs")
        self._client, self.timing_ = client, {}
        if self.derivative in ("auto", "data"):
            fit = self._fit_auto if self.derivative == "auto" else self._fit_data
            return fit(
                x,
                validation,
                u=u,
                t=t,
                feature_names=feature_names,
                system=system,
                params=params,
                validation_u=validation_u,
                validation_t=validation_t,
                progress=progress,
                client=client,
                t_start=t_start,
            )
        train = as_trajectories(x, u, t, feature_names=feature_names, system=system)
        if validation is None:
            val = train
        else:
            val = as_trajectories(
                validation, validation_u, validation_t, feature_names=feature_names, system=system, label="validation"
            )
        self.selection_data_ = "training" if validation is None else "validation"
        sysm = self._resolve_system(train, system, params)
        self.system_, self.model_name_, self.params_ = sysm, sysm.name, sysm.params
        learned, library_states, excl, excl_rows = self._physics(sysm)
        self._exclusion = excl
        for label, trs in (("training", train), ("validation", val)):
            for i, tr in enumerate(trs):
                check_trajectory(tr, f"{label} trajectory {i}", sysm.state_names, sysm.input_names, self.dt_s)
        self.learned_state_names_, self.library_state_names_ = learned, library_states
        self.input_names_ = tuple(sysm.input_names)
        self.warnings_: list[dict] = []
        t_pair = time.perf_counter()
        pairs = pair_samples(
            train, sysm.state_names, library_states, self.kind, self.dt_s, excl, excl_rows, derivative=self.derivative
        )
        self.timing_["pairing_s"] = time.perf_counter() - t_pair
        self._fit_pairs(pairs, sysm, thresholds, val, progress)
        self.surrogate_.set_envelope(training_envelope(train))
        self.fit_time_s_ = time.perf_counter() - t_start
        self.surrogate_.info["fit_time_s"] = self.fit_time_s_
        self.derivative_ = self.derivative
        del self._client
        return self

    def _fit_auto(self, x, validation, *, t_start, **kw):
        """``derivative="auto"``: fit each candidate and keep the best by validation score."""
        from sklearn.base import clone

        fits, scores = {}, {}
        for name in ("midpoint", "weak"):
            est = clone(self).set_params(derivative=name)
            est.fit(x, validation=validation, **kw)
            fits[name], scores[name] = est, float(est.surrogate_.info["validation_window_nrmse"])
        best = min(scores, key=lambda k: (scores[k], k != "midpoint"))
        self.__dict__.update({k: v for k, v in fits[best].__dict__.items() if k.endswith("_") or k.startswith("_")})
        self.derivative_, self.derivative_scores_ = best, scores
        self.timing_ = {k: sum(f.timing_.get(k, 0.0) for f in fits.values()) for k in fits[best].timing_}
        self.__dict__.pop("_client", None)
        self.fit_time_s_ = time.perf_counter() - t_start
        self.surrogate_.info.update(fit_time_s=self.fit_time_s_, derivative=best, derivative_scores=scores)
        return self

    def _fit_data(self, x, validation, *, t_start, **kw):
        """``derivative="data"``: the targets a noise estimate of the training states calls for
        (:func:`~.noise.choose_derivative`), then the fit with them."""
        from sklearn.base import clone

        from sindyc_ev.identification.noise import choose_derivative

        train = as_trajectories(x, kw["u"], kw["t"], feature_names=kw["feature_names"], system=kw["system"])
        sysm = self._resolve_system(train, kw["system"], kw["params"])
        for i, tr in enumerate(train):
            check_trajectory(tr, f"training trajectory {i}", sysm.state_names, sysm.input_names, self.dt_s)
        learned = learned_states(sysm, self.known_kinematics)
        units = {n: sysm.states.unit(n) for n in learned} if hasattr(sysm, "states") else None
        choice = choose_derivative(train, learned, kind=self.kind, units=units)
        est = clone(self).set_params(derivative=choice["method"])
        est.fit(x, validation=validation, **kw)
        self.__dict__.update({k: v for k, v in est.__dict__.items() if k.endswith("_") or k.startswith("_")})
        self.__dict__.pop("_client", None)
        self.derivative_, self.derivative_choice_ = choice["method"], choice
        self.fit_time_s_ = time.perf_counter() - t_start
        self.surrogate_.info.update(fit_time_s=self.fit_time_s_, derivative=choice["method"])
        return self

    def _fit_pairs(self, pairs, sysm, thresholds, val, progress) -> None:
        """Everything after pairing: scaling, library, sweep, selection, refit."""
        library_states, inputs = self.library_state_names_, self.input_names_
        x_all, u_all, y_all = pairs.stacked()
        self.n_samples_ = int(x_all.shape[0])
        self.n_excluded_ = pairs.n_pairs - pairs.n_kept
        self.n_samples_by_state_ = {
            library_states[r]: int(sum(int(m.sum()) for m in masks))
            for rows, masks in pairs.groups
            for r in rows
            if library_states[r] in self.learned_state_names_
        }
        t_lib = time.perf_counter()
        check_excitation(x_all, u_all, y_all, library_states, inputs)
        variables = list(library_states) + list(inputs)
        plan = self._library_plan(variables, len(library_states), sysm.fit_hints)
        scale_vars = plan.is_polynomial if self.scale == "auto" else bool(self.scale)
        scale_targets = self.scale is not False
        self.x_center_, self.x_scale_, self.u_scale_, y_scale_lib = scaling(
            x_all, u_all, y_all, scale_variables=scale_vars, scale_targets=scale_targets
        )
        self._y_scale_lib = y_scale_lib
        centers = np.concatenate([self.x_center_, np.zeros(len(inputs))])
        scales = np.concatenate([self.x_scale_, self.u_scale_])
        self._plan, self._centers, self._scales = plan, centers, scales
        q_all = np.hstack([(x_all - self.x_center_) / self.x_scale_, u_all / self.u_scale_])
        lib = plan.build(centers, scales, data=q_all).fit(q_all)
        self.feature_names_ = lib.get_feature_names(variables)
        spec = plan.spec(lib, centers, scales)
        self._spec, self._lib = spec, (lib if spec is None else None)
        self.powers_ = None if spec is None else spec.powers
        self.offsets_ = None if spec is None else spec.offsets
        n_features = len(self.feature_names_)
        if self.n_samples_ < 2 * n_features:
            raise IdentificationError(
                f"{self.n_samples_} samples are too few for the {library_label(self.library)} library of "
                f"{n_features} terms (need at least {2 * n_features}); use longer trajectories "
                "or a smaller library"
            )
        theta = np.asarray(lib.transform(q_all))
        self._check_rank(theta, variables, len(library_states))
        self._fitted_lib = lib
        groups = self._groups(pairs, lib)
        self.timing_["library_s"] = time.perf_counter() - t_lib
        self._sweep(groups, thresholds, n_features, val, progress)
        t_refit = time.perf_counter()
        self._refit(groups, variables)
        self.timing_["refit_s"] = time.perf_counter() - t_refit

    def _block_lengths(self) -> dict:
        """Library-state row -> weak-form block length in pairs (1: the plain midpoint pairs)."""
        states = self.library_state_names_
        if self.derivative != "weak":
            return {r: 1 for r in range(len(states))}
        w = self.weak_window_s
        seconds = {n: (w.get(n) if isinstance(w, dict) else w) for n in states}
        return {r: max(1, int(round(seconds[n] / self.dt_s))) if seconds[n] else 1 for r, n in enumerate(states)}

    def _groups(self, pairs, lib):
        reduce = self.optimizer is None
        if self.derivative == "weak":
            return self._weak_groups(pairs, lib, reduce)
        groups = []
        self._regressions = []
        for rows, masks in pairs.groups:
            items = [
                ((x[m] - self.x_center_) / self.x_scale_, u[m] / self.u_scale_, y[m] / self._y_scale_lib)
                for x, u, y, m in zip(pairs.x, pairs.u, pairs.y, masks)
                if m.any()
            ]
            zg, wg, yg = [i[0] for i in items], [i[1] for i in items], [i[2] for i in items]
            theta = np.asarray(lib.transform(np.hstack([np.concatenate(zg), np.concatenate(wg)])))
            self._regressions.append((list(rows), theta, np.concatenate(yg)))
            groups.append(reduce_group(rows, theta, np.concatenate(yg), (zg, wg, yg), reduce))
        return groups

    def _weak_groups(self, pairs, lib, reduce):
        """Regressions on block means (:func:`~.pairing.block_means`), one group per sample set and
        block length; ``data`` is None (the refit uses pysindy's optimizer on the same matrices)."""
        lengths = self._block_lengths()
        groups = []
        self._regressions = []
        for rows, masks in pairs.groups:
            for length in sorted({lengths[r] for r in rows}):
                sub = [r for r in rows if lengths[r] == length]
                thetas, ys = [], []
                for x, u, y, m in zip(pairs.x, pairs.u, pairs.y, masks):
                    if not m.any():
                        continue
                    q = np.hstack([(x - self.x_center_) / self.x_scale_, u / self.u_scale_])
                    t_b, y_b = block_means(np.asarray(lib.transform(q)), y / self._y_scale_lib, m, length)
                    thetas.append(t_b)
                    ys.append(y_b)
                theta, yy = np.concatenate(thetas), np.concatenate(ys)
                if theta.shape[0] < 2 * theta.shape[1]:
                    raise IdentificationError(
                        f"the weak form's {theta.shape[0]} blocks of {length} samples are too few for "
                        f"{theta.shape[1]} library terms; use a shorter weak_window_s or more data"
                    )
                self._regressions.append((sub, theta, yy))
                groups.append(reduce_group(sub, theta, yy, None, reduce))
        return groups

    def _learned_rows(self) -> list[int]:
        return [self.library_state_names_.index(n) for n in self.learned_state_names_]

    def _sweep(self, groups, thresholds, n_features, val, progress) -> None:
        n_rows = len(self.library_state_names_)
        t_fit = time.perf_counter()
        bar = tqdm(
            total=len(thresholds),
            desc=f"threshold sweep ({library_label(self.library)})",
            unit="threshold",
            disable=not progress,
            leave=False,
        )
        coefs = sweep_coefficients(
            groups,
            thresholds,
            n_rows,
            n_features,
            optimizer=self.optimizer,
            alpha=self.alpha,
            max_iter=self.max_iter,
            progress=bar,
        )
        bar.close()
        self.timing_["sweep_fit_s"] = time.perf_counter() - t_fit
        t_score = time.perf_counter()
        lr = self._learned_rows()
        sweep, candidates, zero = [], [], []
        val_items = [(f"v{i}", tr) for i, tr in enumerate(val)]
        for thr, coef_lib in zip(thresholds, coefs):
            coef = coef_lib[lr]
            zero.append([self.learned_state_names_[i] for i in range(coef.shape[0]) if not np.any(coef[i])])
            candidates.append(self._surrogate(coef, float(thr)))
        scores = self._score_candidates([c for c, z in zip(candidates, zero) if not z], val_items)
        for thr, sur, zero_rows in zip(thresholds, candidates, zero):
            if zero_rows:
                err, status = float("inf"), "all-zero equation for " + ", ".join(zero_rows)
            else:
                err = scores.pop(0)
                status = "ok" if np.isfinite(err) else "diverged in validation rollouts"
            sweep.append(SweepPoint(float(thr), int(np.count_nonzero(sur.coef)), err, status))
        self.sweep_ = sweep
        self.timing_["sweep_score_s"] = time.perf_counter() - t_score
        errors = [p.validation_window_nrmse for p in sweep]
        if not np.any(np.isfinite(errors)):
            if all(p.status.startswith("all-zero") for p in sweep):
                hint = (
                    "the data are in raw SI units (scale=False): SOC coefficients are ~1e-9 and "
                    "force coefficients ~1e-4, below any useful STLSQ threshold; use scale=True"
                    if self.scale is False
                    else "lower the thresholds"
                )
                raise IdentificationError(f"every threshold gave an all-zero equation ({sweep[0].status}); {hint}")
            raise NoValidModelError(
                "every candidate model diverged or had an all-zero equation in validation "
                f"rollouts ({'; '.join(sorted({p.status for p in sweep}))}); use richer "
                "excitation, a smaller library or a larger threshold"
            )
        chosen = select(errors, [p.complexity for p in sweep], self.selection_tolerance)
        self.threshold_ = sweep[chosen].threshold
        self._chosen = (candidates[chosen], float(errors[chosen]))

    def _score_candidates(self, members, val_items) -> list[float]:
        """The validation score of every candidate (:func:`~.candidates.score_candidates`): all in
        one stacked rollout, or in ``n_jobs`` contiguous chunks on joblib / the Dask client given to
        :meth:`fit` (the same numbers: each candidate's rows are computed alone)."""
        from sindyc_ev.parallel import map_tasks

        client = self._client
        n_chunks = len(client.nthreads()) if client is not None else self.n_jobs
        if n_chunks == -1:
            from sindyc_ev.parallel import usable_cores

            n_chunks = usable_cores()
        n_chunks = max(1, min(int(n_chunks), len(members)))
        bounds = np.linspace(0, len(members), n_chunks + 1).round().astype(int)
        chunks = [members[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        kw = (val_items, self.window_s, self.selection)
        return [
            e
            for part in map_tasks(_score_chunk, [(c, *kw) for c in chunks], jobs=self.n_jobs, client=client)
            for e in part
        ]

    def _refit(self, groups, variables) -> None:
        if self.derivative == "weak":
            self._refit_weak(groups)
            return
        parts = []
        for g in groups:
            # a fresh library (pysindy's CustomLibrary cannot be sklearn-cloned)
            opt = make_optimizer(self.optimizer, self.threshold_, self.alpha, self.max_iter)
            library = self._plan.build(self._centers, self._scales)
            model = (
                ps.SINDy(optimizer=opt, feature_library=library)
                if self.kind == "continuous"
                else ps.DiscreteSINDy(optimizer=opt, feature_library=library)
            )
            zg, wg, yg = g.data
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", category=UserWarning, module="pysindy")
                if self.kind == "continuous":
                    model.fit(zg, t=self.dt_s, x_dot=yg, u=wg, feature_names=variables)
                else:
                    model.fit(zg, t=self.dt_s, x_next=yg, u=wg, feature_names=variables)
            parts.append((g.rows, model))
        n_rows = len(self.library_state_names_)
        self.model_ = parts[0][1] if len(parts) == 1 else _StackedSINDy(parts, n_rows)
        self._finish_refit(np.asarray(self.model_.coefficients(), dtype=float)[self._learned_rows()])

    def _refit_weak(self, groups) -> None:
        """The weak form's final fit: pysindy's optimizer at the chosen threshold on every block."""
        n_rows = len(self.library_state_names_)
        coef_lib = sweep_coefficients(
            groups,
            [self.threshold_],
            n_rows,
            len(self.feature_names_),
            optimizer=self.optimizer,
            alpha=self.alpha,
            max_iter=self.max_iter,
        )[0]
        self.model_ = _RegressionModel(coef_lib, self._fitted_lib, self.feature_names_)
        self._finish_refit(coef_lib[self._learned_rows()])

    def _finish_refit(self, coef) -> None:
        sweep_sur, err = self._chosen
        # at threshold 0 a thresholding optimizer (STLSQ's |c| < threshold) drops nothing: a coefficient
        # that lands on exactly 0.0 in one solve and 1e-16 in the other (a term the data do not excite) is
        # round-off, not another selection; an optimizer without a threshold selects by its own rules
        thresholding = self.optimizer is None or "threshold" in self.optimizer.get_params()
        same = (thresholding and self.threshold_ == 0) or np.array_equal(coef != 0, sweep_sur.coef != 0)
        self.sweep_refit_max_diff_ = float(np.max(np.abs(coef - sweep_sur.coef)))
        if not same:
            warnings.warn(
                f"the full-data refit at threshold {self.threshold_:g} selected other "
                "terms than the sweep (a coefficient sits on the threshold); the refit "
                "is used",
                RuntimeWarning,
                stacklevel=3,
            )
        self.surrogate_ = self._surrogate(coef, self.threshold_)
        self.coef_ = self.surrogate_.coef
        self.y_scale_ = self.surrogate_.y_scale
        self.surrogate_.info.update(
            {
                "threshold": self.threshold_,
                "n_samples": self.n_samples_,
                "selection": self.selection_data_,
                "inputs_linear": bool(self.inputs_linear),
                "n_samples_by_state": self.n_samples_by_state_,
                "validation_window_nrmse": err,
                "selection_criterion": self.selection,
                "derivative": self.derivative,
                "weak_window_s": self.weak_window_s if self.derivative == "weak" else None,
                "optimizer": type(self.optimizer).__name__
                if self.optimizer is not None
                else "STLSQ (QR-reduced sweep)",
                "exclusion": self.surrogate_.fit_exclusion,
                "params_source": self.params_source_,
            }
        )
        del self._chosen

    def _surrogate(self, coef: np.ndarray, threshold: float) -> Surrogate:
        from sindyc_ev.systems import system_source

        s = self.system_
        lr = self._learned_rows()
        kin = {k: v for k, v in s.kinematics.items() if k not in self.learned_state_names_}
        excl = self._exclusion
        return Surrogate(
            kind=self.kind,
            dt_s=self.dt_s,
            state_names=s.state_names,
            input_names=s.input_names,
            state_units=s.state_units,
            input_units=s.input_units,
            learned_state_names=self.learned_state_names_,
            library_state_names=self.library_state_names_,
            features=self._spec,
            coef=coef,
            x_center=self.x_center_,
            x_scale=self.x_scale_,
            u_scale=self.u_scale_,
            y_scale=self._y_scale_lib[lr],
            library=library_label(self.library),
            feature_names=self.feature_names_,
            system=system_source(s),
            state_bounds=s.state_bounds,
            input_bounds=s.input_bounds,
            enforced_bounds=s.enforced_bounds,
            kinematics=kin,
            scales=s.scales,
            roles=s.roles,
            x0=s.default_x0(),
            substeps=self.substeps,
            column_order=s.column_order,
            disturbance_names=tuple(getattr(s, "disturbance_names", ())),
            info={"threshold": threshold},
            fit_exclusion=None
            if excl is None
            else {"state": excl.state, "below": excl.below, "equations": list(excl.equations)},
            pysindy_library=self._lib,
            shifts=self.shifts,
        )

    def _check_rank(self, theta: np.ndarray, variables, n_states: int) -> None:
        norms = np.linalg.norm(theta, axis=0)
        zero = norms <= 1e-12 * max(norms.max(), 1.0)
        self.zero_features_ = [self.feature_names_[i] for i in np.flatnonzero(zero)]
        keep = np.flatnonzero(~zero)
        a = theta[:, keep] / norms[keep]
        # the singular values and right vectors of a tall Θ are those of its QR factor R (n_features rows)
        _, s, vt = np.linalg.svd(np.linalg.qr(a, mode="r"), full_matrices=False)
        if s[-1] > 1e-9 * s[0]:
            return
        null = np.abs(vt[-1])
        involved = [self.feature_names_[keep[i]] for i in np.argsort(null)[::-1][:4] if null[i] > 0.1]
        weak_inputs = [
            v
            for v in variables[n_states:]
            if any(v in name.split(" ") or name.startswith(v + "^") or (" " + v + "^") in name for name in involved)
        ]
        who = (
            f"input(s) {', '.join(weak_inputs)} do not excite the system independently "
            f"(e.g. a two-level PRBS makes u² proportional to u); {INPUT_HINT}"
            if weak_inputs
            else "use more varied excitation or a smaller library"
        )
        cond = s[0] / max(s[-1], 1e-300)
        what = (
            f"the {library_label(self.library)} library is rank-deficient on the training data "
            f"(condition number {cond:.1e}): terms {involved} are linear combinations of the others"
        )
        if self.allow_ill_conditioned:
            message = f"{what}; fitted anyway (allow_ill_conditioned): their coefficients are not identifiable"
            self.warnings_.append(
                {"what": "ill-conditioned library", "condition_number": float(cond), "message": message}
            )
            return
        raise IdentificationError(
            f"{what}; {who}, or pass allow_ill_conditioned=True (identify --allow-ill-conditioned) to fit it knowingly"
        )

    # -- use ----------------------------------------------------------------------------------
    def _check_fitted(self):
        if not hasattr(self, "surrogate_"):
            raise IdentificationError("this SINDyCEstimator is not fitted yet; call fit() first")

    def _library_columns(self, x) -> np.ndarray:
        x = np.asarray(x, float)
        idx = [self.system_.states.index(n) for n in self.library_state_names_]
        return x[..., idx]

    def scale_states(self, x) -> np.ndarray:
        """Scaled library states ``z = (x_S − x_center_) / x_scale_`` of full states ``x`` (pysindy's ``x``)."""
        self._check_fitted()
        return (self._library_columns(x) - self.x_center_) / self.x_scale_

    def scale_inputs(self, u) -> np.ndarray:
        """Scaled inputs ``w = u / u_scale_`` (pysindy's ``u``)."""
        self._check_fitted()
        return np.asarray(u, float) / self.u_scale_

    def predict(self, x, u) -> np.ndarray:
        """Learned-state rate (continuous) or increment (discrete) at full states ``x``, physical units.

        Uses pysindy's ``predict`` on the scaled data.
        """
        self._check_fitted()
        out = np.asarray(self.model_.predict(self.scale_states(x), u=self.scale_inputs(u)))
        return out[..., self._learned_rows()] * self.y_scale_

    def simulate(self, x0, t, u) -> np.ndarray:
        """Free run of the fitted model from ``x0`` under ZOH inputs ``u`` at the times ``t``.

        As pysindy's ``SINDy.simulate(x0, t, u)``, on the full state in physical units: ``t`` is
        a uniform grid at ``dt_s`` (or a number of samples), ``u`` has one row per interval
        (``len(t) - 1``) or per sample (the last row is then unused). Returns an array of shape
        ``(len(t), n_states)``; rows after a divergence are NaN.
        """
        self._check_fitted()
        from sindyc_ev.identification.rollout import rollout, stepper

        sur = self.surrogate_
        grid = np.arange(int(t)) * self.dt_s if np.ndim(t) == 0 else np.asarray(t, dtype=float)
        if grid.ndim != 1 or grid.size < 2 or not np.allclose(np.diff(grid), self.dt_s, rtol=1e-6, atol=1e-9):
            raise IdentificationError(
                f"t must be a uniform time grid at dt_s = {self.dt_s} s with at least "
                "two samples (or a number of samples)"
            )
        u = np.atleast_2d(np.asarray(u, dtype=float))
        if u.shape[0] == 1 and len(sur.input_names) != 1 and u.shape[1] != len(sur.input_names):
            u = u.T
        if u.shape[0] not in (grid.size - 1, grid.size) or u.shape[1] != len(sur.input_names):
            raise IdentificationError(
                f"u must have shape ({grid.size - 1} or {grid.size}, "
                f"{len(sur.input_names)}) for {grid.size} times, got {u.shape}"
            )
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (len(sur.state_names),):
            raise IdentificationError(
                f"x0 must have {len(sur.state_names)} entries {sur.state_names}, got shape {x0.shape}"
            )
        return rollout(stepper(sur, self.dt_s, self.substeps), x0, u[: grid.size - 1])

    def score(self, x, t=None, u=None, *, feature_names=None) -> float:
        """Coefficient of determination R² of the free run, pooled over the learned states.

        Each trajectory is simulated from its first state under its own inputs
        (:meth:`simulate`); per learned state, R² = 1 − Σ(x − x̂)² / Σ(x − x̄)² over all
        samples, then averaged over the states (scikit-learn's convention: 1 is a perfect
        model, 0 is no better than each state's mean, a diverged run is ``-inf``). ``x``, ``t``
        and ``u`` as in :meth:`fit`.
        """
        self._check_fitted()
        _check_time_argument(t)
        trajs = as_trajectories(x, u, t, feature_names=feature_names, system=self.system_, label="score")
        names = list(self.surrogate_.state_names)
        idx = [names.index(n) for n in self.learned_state_names_]
        true_parts, pred_parts = [], []
        for tr in trajs:
            true_parts.append(tr.states[:, idx])
            pred_parts.append(self.simulate(tr.states[0], tr.time_s, tr.inputs)[:, idx])
        true, pred = np.vstack(true_parts), np.vstack(pred_parts)
        if not np.all(np.isfinite(pred)):
            return -np.inf
        ss_tot = ((true - true.mean(axis=0)) ** 2).sum(axis=0)
        varying = ss_tot > 0
        if not varying.any():
            raise IdentificationError("score: every learned state is constant in the data; R² is undefined")
        ss_res = ((true - pred) ** 2).sum(axis=0)
        return float(np.mean(1.0 - ss_res[varying] / ss_tot[varying]))

    def uncertainty(self) -> dict:
        """Closed-form standard errors of the selected coefficients: ordinary least squares on the
        active terms of each learned equation (the regression it was fitted on: pairs or weak-form
        blocks), ``Cov(ξ_S) = σ² (Θ_Sᵀ Θ_S)⁻¹`` with ``σ² = RSS / (n − |S|)``, propagated exactly to
        the physical monomials of :meth:`~.surrogate.Surrogate.equation_terms` (a linear map).

        Conditional on the selected terms (a dropped term has no spread here; bagging,
        :meth:`ensemble`, also shows how often each term is selected) and on independent residuals
        (correlated noise makes it optimistic). One least-squares solve per equation: cheap enough
        to be the default of ``identify``.

        Returns
        -------
        dict
            ``{"terms": {state: [{"term", "value", "std"}, ...]}, "features": {state: [{"feature",
            "value", "std"}, ...]}, "sigma": {state: residual std (scaled target)}, "dof": {state: n − |S|},
            "method"}``; ``terms`` is empty for a library without closed form.
        """
        from sindyc_ev.identification.surrogate import _combine, _expand_feature

        self._check_fitted()
        lr = self._learned_rows()
        sur = self.surrogate_
        spec = sur.features_spec
        if spec is not None:
            variables = list(sur.library_state_names) + list(sur.input_names)
            centers = np.concatenate([sur.x_center, np.zeros(sur.n_inputs)])
            scales = np.concatenate([sur.x_scale, sur.u_scale])
            expanded = [_expand_feature(spec, k, variables, centers, scales) for k in range(spec.n_features)]
        terms, features, sigma, dof = {}, {}, {}, {}
        for rows, theta, y in self._regressions:
            for r in rows:
                if r not in lr:
                    continue
                i = lr.index(r)
                state = self.learned_state_names_[i]
                coef = np.asarray(sur.coef[i], dtype=float)
                active = np.flatnonzero(coef)
                a = theta[:, active]
                n_dof = a.shape[0] - active.size
                xi, *_ = np.linalg.lstsq(a, y[:, r], rcond=None)
                rss = float(np.sum((y[:, r] - a @ xi) ** 2))
                s2 = rss / n_dof if n_dof > 0 else float("nan")
                cov = s2 * np.linalg.pinv(a.T @ a)
                sigma[state], dof[state] = float(np.sqrt(s2)), int(n_dof)
                features[state] = [
                    {
                        "feature": self.feature_names_[k],
                        "value": float(coef[k]),
                        "std": float(np.sqrt(max(cov[m, m], 0.0))),
                    }
                    for m, k in enumerate(active)
                ]
                if spec is None:
                    continue
                keys = sorted({key for k in active for key in expanded[k]})
                jac = np.array([[expanded[k].get(key, 0.0) for k in active] for key in keys]) * sur.y_scale[i]
                std = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", jac, cov, jac), 0.0))
                by_label = {
                    _monomial_label(m): c
                    for c, m in _combine(expanded, coef * sur.y_scale[i], len(variables), variables)
                }
                rows_out = []
                for key, sd in zip(keys, std):
                    mono = dict(_combine([{key: 1.0}], [1.0], len(variables), variables)[0][1])
                    label = _monomial_label(mono)
                    if label in by_label:
                        rows_out.append({"term": label, "value": float(by_label[label]), "std": float(sd)})
                terms[state] = sorted(rows_out, key=lambda t: str(t["term"]))
        return {
            "terms": terms,
            "features": features,
            "sigma": sigma,
            "dof": dof,
            "method": "ordinary least squares on each equation's selected terms (the regression it was fitted on), "
            "Cov = sigma^2 (Theta_S^T Theta_S)^-1, sigma^2 = RSS / (n - |S|), propagated to the SI terms; "
            "conditional on the selected terms and on independent residuals (bagging: identify --ensemble N)",
        }

    def ensemble(self, n_models: int = 20, seed: int = 0, *, n_jobs: int = 1, client=None) -> dict:
        """Coefficient uncertainty and inclusion probability per term, by bagging at the selected
        threshold: pysindy's optimizer (STLSQ) on ``n_models`` bootstrap samples of the regression rows
        (pairs, or weak-form blocks).

        Model ``i`` draws its rows from ``numpy.random.default_rng([seed, i])`` and STLSQ sees the
        QR-reduced sample (:func:`~.selection.reduce_group`: the same coefficients, ``n_features`` rows),
        so the models are independent tasks: ``n_jobs`` loky workers or a Dask ``client`` give the same
        numbers as one process. Each model is expanded to physical units
        (:meth:`~.surrogate.Surrogate.equation_terms`). Returns ``{"terms": {state: [{"term",
        "inclusion_probability", "mean", "std", "selected"}, ...]}, "features": {state: [{"feature",
        "inclusion_probability"}, ...]}, ...}``: physical monomials (``selected``: the coefficient in the
        fitted model, 0 if absent) and the library features (scaled; a physical monomial collects
        several centred features, so the features' inclusion is the sparsity that was chosen).
        """
        from sindyc_ev.parallel import map_tasks

        self._check_fitted()
        n_rows = len(self.library_state_names_)
        n_models = int(n_models)
        opt = (self.optimizer, self.threshold_, self.alpha, self.max_iter)
        regs = [(list(rows), theta, y) for rows, theta, y in self._regressions]
        n_chunks = max(1, min(n_models, len(client.nthreads()) if client is not None else abs(int(n_jobs)) * 2))
        bounds = np.linspace(0, n_models, n_chunks + 1).round().astype(int)
        tasks = [
            (regs, list(range(a, b)), seed, n_rows, len(self.feature_names_), opt)
            for a, b in zip(bounds[:-1], bounds[1:])
        ]
        coefs = np.concatenate([c for c in map_tasks(_bagged_models, tasks, jobs=n_jobs, client=client) if len(c)])
        lr = self._learned_rows()
        fitted = self.surrogate_.equation_terms()
        terms: dict = {}
        for i in range(n_models):
            for state, items in self._surrogate(coefs[i][lr], self.threshold_).equation_terms().items():
                for c, mono in items:
                    key = _monomial_label(mono)
                    terms.setdefault(state, {}).setdefault(key, []).append(c)
        out = {}
        for state, by_term in terms.items():
            sel = {_monomial_label(m): c for c, m in fitted.get(state, [])}
            rows = []
            for key, vals in by_term.items():
                vals = np.asarray(vals + [0.0] * (n_models - len(vals)))
                rows.append(
                    {
                        "term": key,
                        "inclusion_probability": float(np.mean(vals != 0)),
                        "mean": float(vals.mean()),
                        "std": float(vals.std(ddof=1)) if n_models > 1 else 0.0,
                        "selected": float(sel.get(key, 0.0)),
                    }
                )
            out[state] = sorted(rows, key=lambda r: (-r["inclusion_probability"], r["term"]))
        learned = coefs[:, lr]
        features = {
            state: sorted(
                (
                    {"feature": f, "inclusion_probability": float(np.mean(learned[:, i, j] != 0))}
                    for j, f in enumerate(self.feature_names_)
                ),
                key=lambda r: (-r["inclusion_probability"], r["feature"]),
            )
            for i, state in enumerate(self.learned_state_names_)
        }
        return {
            "terms": out,
            "features": features,
            "n_models": int(n_models),
            "threshold": self.threshold_,
            "method": "bagging: pysindy's optimizer at the selected threshold on bootstrap samples of the "
            "regression rows (model i drawn with numpy default_rng([seed, i])); terms in SI units "
            "(centring expanded), inclusion of a library feature = share of models where it is kept",
            "seed": int(seed),
        }

    def equations(self, precision: int = 4) -> list[str]:
        """The identified equations in physical units, one line per state: the surrogate's
        (:meth:`~.surrogate.Surrogate.equations`; known kinematics marked as such)."""
        self._check_fitted()
        return self.surrogate_.equations(precision)

    def equations_scaled(self, precision: int = 3) -> list[str]:
        """pysindy's equations of the learned states, in the centred, scaled coordinates it fitted."""
        self._check_fitted()
        eqs = self.model_.equations(precision)
        return [eqs[r] for r in self._learned_rows()]

    def to_surrogate(self) -> Surrogate:
        """The selected model as a :class:`Surrogate`."""
        self._check_fitted()
        return self.surrogate_
