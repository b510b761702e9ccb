"""A fitted SINDyC surrogate as plain numbers: library, coefficients, scaling.

:class:`Surrogate` needs neither pysindy nor the training data. It is a
:class:`~sindyc_ev.system.BaseSystem` with **one state convention**: every
method takes and returns the *full* state of the system it was identified
from (``rhs``, ``step``, ``casadi_rhs``, ``casadi_step``, ``features``,
``predict_scaled``, ``linearize``); the subset it learned is named by
:attr:`~Surrogate.learned_state_names`. It evaluates

* continuous kind: ``dx_L/dt = σ_y ⊙ (Θ(z, w) Ξᵀ)``
* discrete kind:   ``x_L[k+1] = x_L[k] + σ_y ⊙ (Θ(z, w) Ξᵀ)``

with the learned states ``x_L`` (the EV: ``v_mps, soc_pct[, temp_c]``), the
scaled library states ``z = (x_S − μ_x) / σ_x`` and inputs ``w = u / σ_u``, the
features ``Θ`` of :class:`~.features.FeatureSpec` over ``q = (z, w)`` and the
coefficients ``Ξ`` exactly as pysindy fitted them. Known kinematics
(``ds/dt = v``) are added back — for a discrete surrogate as the trapezoid
``s[k+1] = s[k] + Δt (v[k] + v[k+1]) / 2`` — as are the known shifts of delay
coordinates (:attr:`~Surrogate.shifts`, ``h2_v_lag1[k+1] = h2_v[k]``, exact and never
fitted; :mod:`.lags`) — and steps are projected onto the
bounds the plant enforces (``v ≥ 0``), so a controller takes a surrogate or the
true system unchanged.

:meth:`~Surrogate.equations` and :meth:`~Surrogate.equation_terms` undo the
scaling: every learned equation expanded into monomials of the raw physical
variables (SI units of the names), e.g. the EV's ``dv_mps/dt`` in m/s per s.
:attr:`~Surrogate.envelope` holds the training data's per-variable range, and
:meth:`~Surrogate.outside_envelope` says where the surrogate extrapolates.
"""

from __future__ import annotations

from collections.abc import Mapping
from math import comb

import numpy as np

from sindyc_ev.errors import IdentificationError, SystemDefinitionError
from sindyc_ev.identification.baselines import full_state, full_state_symbolic
from sindyc_ev.system import BaseSystem

__all__ = ["Surrogate", "training_envelope"]

#: Default margin of :meth:`Surrogate.outside_envelope`, as a share of each variable's training range.
ENVELOPE_MARGIN = 0.1


class Surrogate(BaseSystem):
    """Polynomial (or Fourier) SINDyC surrogate of a system.

    Parameters
    ----------
    kind : {"continuous", "discrete"}
    dt_s : float
        Sample time of the data; the step of :meth:`step` (and the only step of a
        discrete surrogate).
    state_names, input_names : sequence of str
        The full state and the inputs of the identified system.
    learned_state_names : sequence of str
        States whose equations were identified; every other state is kinematic
        (:attr:`kinematics`).
    library_state_names : sequence of str
        States that enter the library (scaled by ``x_center``, ``x_scale``).
    features : FeatureSpec
        Closed form of the library over ``(library states, inputs)``.
    coef : array-like, shape (n_learned, n_features)
        Coefficients in scaled coordinates (pysindy's ``coefficients()``).
    x_center, x_scale : array-like, shape (n_library_states,)
    u_scale : array-like, shape (n_inputs,)
    y_scale : array-like, shape (n_learned,)
    library : str, default="poly2"
    feature_names : list of str, optional
    system : dict, optional
        ``{"name", "source", "params"}`` of the identified system (see
        :func:`sindyc_ev.systems.system_source`), to rebuild it (:meth:`true_model`).
    state_units, input_units : sequence of str, optional
    state_bounds, input_bounds, enforced_bounds : dict, optional
    kinematics : dict, optional
    scales, roles : dict, optional
    x0 : sequence of float, optional
    substeps : int, default=2
        RK4 sub-steps of :meth:`step` for a continuous surrogate.
    column_order : sequence of str, optional
    fit_exclusion : dict, optional
        Provenance: the sample pairs left out of the regression.
    info : dict, optional
        Free-form provenance (threshold, fit time...).
    shifts : dict state -> str, optional
        Known shifts of a discrete surrogate's delay coordinates: ``{state: source}`` means
        ``state[k+1] = source[k]`` exactly, ``source`` a state or an input (:mod:`.lags`).
        Such states are neither learned nor kinematic.
    envelope : dict name -> (float, float), optional
        The training data's ``(min, max)`` per state and input (:func:`training_envelope`);
        ``None`` (e.g. a file written before it was stored): unknown, and
        :meth:`outside_envelope` refuses to answer.
    pysindy_library : fitted pysindy library, optional
        Only for a library without closed form (``features=None``): numpy evaluation
        through pysindy, no JSON export, no CasADi.
    """

    projects_steps = True

    def __init__(
        self,
        *,
        kind,
        dt_s,
        state_names,
        input_names,
        learned_state_names,
        library_state_names,
        features,
        coef,
        x_center,
        x_scale,
        u_scale,
        y_scale,
        library="poly2",
        feature_names=None,
        system=None,
        state_units=None,
        input_units=None,
        state_bounds=None,
        input_bounds=None,
        enforced_bounds=None,
        kinematics=None,
        scales=None,
        roles=None,
        x0=None,
        substeps=2,
        column_order=None,
        fit_exclusion=None,
        info=None,
        envelope=None,
        pysindy_library=None,
        shifts=None,
        disturbance_names=(),
    ):
        if kind not in ("continuous", "discrete"):
            raise IdentificationError(f"kind must be 'continuous' or 'discrete', got {kind!r}")
        self.kind = kind
        self.library = str(library)
        self.system_info = dict(system or {})
        sys_name = str(self.system_info.get("name", "system"))
        su = state_units or [""] * len(state_names)
        iu = input_units or [""] * len(input_names)
        try:
            params = self.system_info.get("params", {})
            if self.system_info.get("source") in (None, "registry"):
                params = _params_for(sys_name, params)
            self._init_metadata(
                f"sindyc-{sys_name}-{self.library}-{kind}",
                list(zip(state_names, su)),
                list(zip(input_names, iu)),
                params=params,
                state_bounds=state_bounds,
                input_bounds=input_bounds,
                x0=x0,
                kinematics=kinematics,
                enforced_bounds=enforced_bounds,
                scales=scales,
                roles=roles,
                substeps=int(substeps),
                dt_s=dt_s,
                column_order=column_order,
                disturbances=tuple(disturbance_names or ()),
            )
        except SystemDefinitionError as exc:
            raise IdentificationError(f"surrogate: {exc}") from None
        self.model_name = sys_name
        self.learned_state_names = tuple(learned_state_names)
        self.library_state_names = tuple(library_state_names)
        self.features_spec = features
        self.coef = np.asarray(coef, dtype=float)
        self.x_center = np.asarray(x_center, dtype=float)
        self.x_scale = np.asarray(x_scale, dtype=float)
        self.u_scale = np.asarray(u_scale, dtype=float)
        self.y_scale = np.asarray(y_scale, dtype=float)
        self.feature_names = list(feature_names) if feature_names is not None else None
        self.fit_exclusion = dict(fit_exclusion) if fit_exclusion else None
        self.info = dict(info or {})
        self._pysindy_library = pysindy_library
        self.shifts = {str(k): str(v) for k, v in dict(shifts or {}).items()}
        self._check()
        self._il = np.array(self.states.indices(self.learned_state_names), dtype=int)
        self._is = np.array(self.states.indices(self.library_state_names), dtype=int)
        self._kin = [(self.states.index(s), self.states.index(r)) for s, r in self.kinematics.items()]
        self._shift = [
            (self.states.index(s), src in self.states, (self.states if src in self.states else self.inputs).index(src))
            for s, src in self.shifts.items()
        ]
        self._raw_ok = self._reads_raw()
        self._true = None
        self.envelope = None
        self.set_envelope(envelope)

    # -- checks ---------------------------------------------------------------------------
    def _check(self) -> None:
        ns, nl, ni = len(self.library_state_names), len(self.learned_state_names), self.n_inputs
        for what, names in (
            ("learned_state_names", self.learned_state_names),
            ("library_state_names", self.library_state_names),
        ):
            bad = [n for n in names if n not in self.states]
            if bad:
                raise IdentificationError(f"surrogate {what} {bad} are not states {self.state_names}")
        self._check_shifts()
        missing = [
            n
            for n in self.state_names
            if n not in self.learned_state_names and n not in self.kinematics and n not in self.shifts
        ]
        if missing:
            raise IdentificationError(f"surrogate: states {missing} are neither learned nor kinematic nor shifted")
        if self.features_spec is None and self._pysindy_library is None:
            raise IdentificationError("surrogate: no features (a FeatureSpec or a fitted pysindy library)")
        nf = self.features_spec.n_features if self.features_spec is not None else self.coef.shape[-1]
        if self.features_spec is not None:
            try:
                self.features_spec.check()
            except ValueError as exc:
                raise IdentificationError(f"surrogate library: {exc}") from None
            if self.features_spec.n_variables != ns + ni:
                raise IdentificationError(
                    f"surrogate library has {self.features_spec.n_variables} variables, "
                    f"expected {ns + ni} (library states and inputs)"
                )
        checks = [
            (self.coef.shape == (nl, nf), "coef", f"({nl}, {nf})", self.coef.shape),
            (self.x_center.shape == (ns,), "x_center", f"({ns},)", self.x_center.shape),
            (self.x_scale.shape == (ns,), "x_scale", f"({ns},)", self.x_scale.shape),
            (self.u_scale.shape == (ni,), "u_scale", f"({ni},)", self.u_scale.shape),
            (self.y_scale.shape == (nl,), "y_scale", f"({nl},)", self.y_scale.shape),
        ]
        for ok, name, want, got in checks:
            if not ok:
                raise IdentificationError(f"surrogate {name} must have shape {want}, got {got}")
        for name in ("coef", "x_center", "x_scale", "u_scale", "y_scale"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise IdentificationError(f"surrogate {name} contains NaN or inf")
        if np.any(self.x_scale <= 0) or np.any(self.u_scale <= 0) or np.any(self.y_scale <= 0):
            raise IdentificationError("surrogate scales must be > 0")

    def _check_shifts(self) -> None:
        if not self.shifts:
            return
        if self.kind != "discrete":
            raise IdentificationError("surrogate shifts (delay coordinates) need kind='discrete'")
        for state, src in self.shifts.items():
            if state not in self.states:
                raise IdentificationError(f"surrogate shifts name {state!r}, which is not a state {self.state_names}")
            if state in self.learned_state_names or state in self.kinematics:
                raise IdentificationError(f"surrogate shift state {state!r} is also learned or kinematic")
            if src not in self.states and src not in self.inputs:
                raise IdentificationError(
                    f"surrogate shift {state!r} = {src!r}[k]: {src!r} is neither a state nor an input"
                )

    def _apply_shifts(self, out, x, u):
        for i, is_state, j in self._shift:
            out[..., i] = x[..., j] if is_state else u[..., j]
        return out

    # -- the identified system --------------------------------------------------------------
    @property
    def known_kinematics(self) -> bool:
        """True if some state follows known kinematics (not learned)."""
        return bool(self.kinematics)

    @property
    def powers(self) -> np.ndarray:
        return self.features_spec.powers

    @property
    def offsets(self) -> np.ndarray:
        return self.features_spec.offsets

    def true_model(self):
        """The identified system: the one attached (:meth:`attach_system`), or the registered system
        of that name built with the stored parameters. A system from a user's file is never imported
        from the surrogate's own description; attach it."""
        if self._true is None:
            self._true = _rebuild_system(self.system_info)
        return self._true

    def attach_system(self, system) -> Surrogate:
        """Give the surrogate the system it was identified from (e.g. the ``--system FILE.py:NAME``
        of the command line), checked against the stored description: name, state and input names
        and units, and parameter values. Returns ``self``."""
        info = self.system_info
        problems = []
        if system.name != self.model_name:
            problems.append(f"it is {system.name!r}, the surrogate was identified on {self.model_name!r}")
        for what, ours, theirs in (("states", self.states, system.states), ("inputs", self.inputs, system.inputs)):
            if tuple(ours.names) != tuple(theirs.names) or tuple(ours.units) != tuple(theirs.units):
                problems.append(
                    f"its {what} are {list(zip(theirs.names, theirs.units))}, the surrogate's "
                    f"{list(zip(ours.names, ours.units))}"
                )
        stored = info.get("params")
        if stored and dict(system.params_dict()) != dict(stored):
            differ = sorted(
                k for k in set(stored) | set(system.params_dict()) if stored.get(k) != system.params_dict().get(k)
            )
            problems.append(f"its parameters differ in {differ[:8]} (the surrogate's were {stored})")
        if problems:
            raise IdentificationError(
                f"the system given is not the one this surrogate was identified from: {'; '.join(problems)}"
            )
        self._true = system
        return self

    def default_x0(self, *args, **kwargs) -> np.ndarray:
        """The identified system's default initial state (its own arguments, e.g. ``soc_pct``)."""
        if args or kwargs:
            return self.true_model().default_x0(*args, **kwargs)
        try:
            return self.true_model().default_x0()
        except IdentificationError:
            return self.x0.copy()

    # -- numeric evaluation -------------------------------------------------------------------
    def _q(self, x, u):
        xs = x[..., self._is]
        return np.concatenate([(xs - self.x_center) / self.x_scale, u / self.u_scale], axis=-1)

    def features(self, x, u) -> np.ndarray:
        """Library Θ(z, w) of full states ``x`` and inputs ``u`` (rows are samples)."""
        x, u = self._check_xu(x, u)
        x, u = self._broadcast(x, u)
        return self._features(x, u)

    def _reads_raw(self) -> bool:
        """Whether the expression features may read the physical states and inputs themselves: their variables
        are scaled as this surrogate's (as every fit makes them), so the values are the same but exact. Decided
        once, at construction (``_raw_ok``): a surrogate's scaling is not reassigned."""
        spec = self.features_spec
        if spec is None or not spec.expressions or spec.expr_centers is None or spec.expr_scales is None:
            return False
        centers = np.concatenate([self.x_center, np.zeros(self.u_scale.shape[0])])
        scales = np.concatenate([self.x_scale, self.u_scale])
        return bool(np.array_equal(spec.expr_centers, centers) and np.array_equal(spec.expr_scales, scales))

    def _features(self, x, u) -> np.ndarray:
        q = self._q(x, u)
        if self.features_spec is not None:
            raw = np.concatenate([x[..., self._is], u], axis=-1) if self._raw_ok else None
            return self.features_spec.evaluate(q, raw)
        lead = q.shape[:-1]
        return np.asarray(self._pysindy_library.transform(q.reshape(-1, q.shape[-1]))).reshape(lead + (-1,))

    def _broadcast(self, x, u):
        if x.shape[:-1] == u.shape[:-1]:
            return x, u
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.broadcast_to(x, shape + x.shape[-1:]), np.broadcast_to(u, shape + u.shape[-1:])

    def predict_scaled(self, x, u) -> np.ndarray:
        """``Θ(z, w) Ξᵀ``: what pysindy's ``predict(z, w)`` returns for the learned rows."""
        return self.features(x, u) @ self.coef.T

    def _evaluate(self, x, u) -> np.ndarray:
        x, u = self._check_xu(x, u)
        x, u = self._broadcast(x, u)
        return self._assemble(x, u, self._features(x, u) @ self.coef.T)

    def _assemble(self, x, u, learned_scaled) -> np.ndarray:
        """The full right-hand side (or step) from the learned rows ``Θ Ξᵀ`` (scaled): the known
        kinematics and the shifts of delay coordinates added (also :mod:`.candidates`' stacks)."""
        out = full_state(x, learned_scaled * self.y_scale, self._il, self._kin, self.kind, self.dt_s)
        return self._apply_shifts(out, x, u) if self._shift else out

    # -- CasADi -------------------------------------------------------------------------------
    def _symbolic(self, x, u):
        import casadi as ca

        if self.features_spec is None:
            raise IdentificationError(
                f"the {self.library} library has no closed form here, so {self.name} has no CasADi "
                "function; controllers need one (use a polynomial or Fourier library)"
            )
        xs = ca.vertcat(*[x[int(i)] for i in self._is]) if len(self._is) else ca.SX(0, 1)
        q = ca.vertcat((xs - self.x_center) / self.x_scale, u / self.u_scale)
        raw = ca.vertcat(xs, u) if self._raw_ok else None
        learned = ca.mtimes(ca.DM(self.coef), self.features_spec.casadi(q, raw)) * ca.DM(self.y_scale)
        out = full_state_symbolic(x, learned, self._il, self._kin, self.kind, self.dt_s)
        if not self._shift:
            return out
        rows = [out[i] for i in range(out.shape[0])]
        for i, is_state, j in self._shift:
            rows[i] = x[j] if is_state else u[j]
        return ca.vertcat(*rows)

    # -- linear models --------------------------------------------------------------------------
    @property
    def is_linear(self) -> bool:
        """True if every feature is polynomial of total degree ≤ 1."""
        return self.features_spec is not None and self.features_spec.is_linear

    def _affine_learned(self):
        """(A_S, B, c) of the learned map in physical units (library-state columns)."""
        spec = self.features_spec
        ns, nl = len(self.library_state_names), len(self.learned_state_names)
        a = np.zeros((nl, ns))
        b = np.zeros((nl, self.n_inputs))
        c = np.zeros(nl)
        coef = self.coef * spec.gains  # (column scales: 1 for the polynomial libraries)
        for i, row in enumerate(spec.powers):
            j = np.flatnonzero(row)
            if j.size == 0:
                c += coef[:, i]
                continue
            c += coef[:, i] * spec.offsets[i, j[0]]  # (q_j + o) = q_j + o
            if j[0] < ns:
                a[:, j[0]] += coef[:, i] / self.x_scale[j[0]]
            else:
                b[:, j[0] - ns] += coef[:, i] / self.u_scale[j[0] - ns]
        c = c - a @ self.x_center
        ys = self.y_scale[:, None]
        return a * ys, b * ys, c * self.y_scale

    def linear_matrices(self) -> dict:
        """Full-state affine models of a linear surrogate, in the units of the names.

        Returns
        -------
        dict
            ``{"continuous": {"A", "B", "c"}, "discrete": {"A", "B", "c", "dt_s"}}``:
            ``xdot = A x + B u + c`` and ``x[k+1] = A x[k] + B u[k] + c`` (zero-order hold
            at ``dt_s``, by the matrix exponential). For a discrete surrogate the
            continuous model is the matrix logarithm of the discrete one (``None`` if
            that logarithm is not real).
        """
        if not self.is_linear:
            raise IdentificationError(
                f"the {self.library} surrogate is not linear; linear_matrices needs library='linear'"
            )
        from scipy.linalg import expm, logm  # imported on first use: loading a surrogate stays light

        if self.dt_s is None:  # (a surrogate is identified on a sampling step; a guard for hand-made ones)
            raise IdentificationError("linear_matrices needs the surrogate's sampling step dt_s; it has none")

        a_s, b_l, c_l = self._affine_learned()
        n, m = self.n_states, self.n_inputs
        a_l = np.zeros((len(self._il), n))
        a_l[:, self._is] = a_s
        if self.kind == "continuous":
            a = np.zeros((n, n))
            b = np.zeros((n, m))
            c = np.zeros(n)
            a[self._il] = a_l
            b[self._il] = b_l
            c[self._il] = c_l
            for i, r in self._kin:
                a[i, r] = 1.0
            big = np.zeros((n + m + 1, n + m + 1))
            big[:n, :n], big[:n, n : n + m], big[:n, -1] = a, b, c
            phi = expm(big * self.dt_s)
            disc = {"A": phi[:n, :n], "B": phi[:n, n : n + m], "c": phi[:n, -1], "dt_s": self.dt_s}
            return {"continuous": {"A": a, "B": b, "c": c}, "discrete": disc}
        ad = np.eye(n)
        bd = np.zeros((n, m))
        cd = np.zeros(n)
        ad[self._il] += a_l
        bd[self._il] = b_l
        cd[self._il] = c_l
        for i, is_state, j in self._shift:  # state[k+1] = source[k]
            ad[i] = 0.0
            (ad if is_state else bd)[i, j] = 1.0
        for i, r in self._kin:  # s[k+1] = s[k] + dt/2 (v[k] + v[k+1])
            ad[i, :] = np.eye(n)[i] + 0.5 * self.dt_s * (np.eye(n)[r] + ad[r])
            bd[i] = 0.5 * self.dt_s * bd[r]
            cd[i] = 0.5 * self.dt_s * cd[r]
        disc = {"A": ad, "B": bd, "c": cd, "dt_s": self.dt_s}
        big = np.eye(n + m + 1)
        big[:n, :n], big[:n, n : n + m], big[:n, -1] = ad, bd, cd
        try:  # a delay model's shift rows make A singular: no continuous-time equivalent
            log = None if self._shift else logm(big) / self.dt_s
        except (ValueError, np.linalg.LinAlgError):
            log = None
        if log is not None and np.all(np.isfinite(log)) and np.max(np.abs(np.imag(log))) < 1e-9:
            log = np.real(log)
            cont = {"A": log[:n, :n], "B": log[:n, n : n + m], "c": log[:n, -1]}
        else:
            cont = None
        return {"continuous": cont, "discrete": disc}

    # -- training envelope -------------------------------------------------------------------------
    def set_envelope(self, envelope) -> None:
        """Store the training data's ``{name: (min, max)}`` (states and inputs; other names are refused).

        ``None`` clears it. See :func:`training_envelope`.
        """
        if envelope is None:
            self.envelope = None
            return
        known = set(self.state_names) | set(self.input_names)
        out = {}
        for name, bounds in dict(envelope).items():
            if name not in known:
                raise IdentificationError(
                    f"surrogate envelope names {name!r}, which is neither a state "
                    f"{self.state_names} nor an input {self.input_names}"
                )
            try:
                lo, hi = (float(b) for b in bounds)
            except (TypeError, ValueError):
                raise IdentificationError(f"surrogate envelope[{name!r}] must be (min, max), got {bounds!r}") from None
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise IdentificationError(
                    f"surrogate envelope[{name!r}] must be finite with min <= max, got ({lo}, {hi})"
                )
            out[name] = (lo, hi)
        self.envelope = out

    def outside_envelope(self, x, u, margin: float = ENVELOPE_MARGIN) -> np.ndarray:
        """Where the surrogate is asked about points outside its training data.

        A point is outside when a variable its learned equations depend on (a library
        state or an input) lies further than ``margin`` times that variable's training
        range below the training minimum or above the maximum. Nothing is printed or
        counted here; the closed loop counts (``outside_training_envelope_steps``).

        Parameters
        ----------
        x : array-like, shape (..., n_states)
            Full states.
        u : array-like, shape (..., n_inputs)
        margin : float, default=0.1

        Returns
        -------
        ndarray of bool, shape (...)
        """
        if self.envelope is None:
            raise IdentificationError(
                f"{self.name} has no training envelope (a surrogate written before "
                "sindyc-ev stored one); re-identify it to get one"
            )
        if not (np.isfinite(margin) and margin >= 0):
            raise IdentificationError(f"margin must be a finite number >= 0, got {margin!r}")
        x, u = self._check_xu(x, u)
        x, u = self._broadcast(x, u)
        out = np.zeros(x.shape[:-1], dtype=bool)
        for names, values, layout in ((self.library_state_names, x, self.states), (self.input_names, u, self.inputs)):
            for name in names:
                if name not in self.envelope:
                    continue
                lo, hi = self.envelope[name]
                tol = margin * (hi - lo)
                v = values[..., layout.index(name)]
                out |= (v < lo - tol) | (v > hi + tol)
        return out

    # -- equations in physical units -----------------------------------------------------------------
    def equation_terms(self) -> dict:
        """The learned equations, unscaled, as monomials of the raw physical variables.

        Each feature of the library is expanded exactly — ``((x − μ)/σ)^k`` by the
        binomial theorem, products of variables multiplied out, an uncentred variable of
        a product feature as ``x/σ`` — and equal monomials are summed. The result is in
        the units of the names: for a continuous surrogate the rate ``d(state)/dt``
        per second, for a discrete one the increment ``state[k+1] − state[k]`` over one
        step of ``dt_s`` (the right side at step ``k``). A sine or cosine factor (a
        Fourier library) is kept as a named function of its raw variable, e.g.
        ``"sin(0.5*(v_mps - 12.3))"``, with power 1. Kinematic states (known, not
        learned) are not here; see :attr:`kinematics` and :meth:`equations`.

        Returns
        -------
        dict
            ``{learned state: [(coefficient, {variable: power}), ...]}``, the constant term
            with ``{}``, ordered by degree as pysindy orders features; terms that cancel
            to round-off are left out.
        """
        if self.features_spec is None:
            raise IdentificationError(
                f"the {self.library} library has no closed form here, so {self.name} has no equations in physical units"
            )
        variables = list(self.library_state_names) + list(self.input_names)
        centers = np.concatenate([self.x_center, np.zeros(self.n_inputs)])
        scales = np.concatenate([self.x_scale, self.u_scale])
        features = [
            _expand_feature(self.features_spec, k, variables, centers, scales)
            for k in range(self.features_spec.n_features)
        ]
        return {
            state: _combine(features, self.coef[i] * self.y_scale[i], len(variables), variables)
            for i, state in enumerate(self.learned_state_names)
        }

    def equations(self, precision: int = 4) -> list[str]:
        """The equations of every state in physical units, as text (:meth:`equation_terms` written out).

        Continuous: ``"dv_mps/dt = 0.0004488*f_acc_n - ... - 0.09992   [m/s/s]"``; discrete:
        ``"v_mps[k+1] - v_mps[k] = ...   [m/s per 1 s step; right side at step k]"`` (the
        increment). Known kinematics read ``"ds_m/dt = v_mps   (known kinematics)"``.
        Coefficients have ``precision`` significant digits.
        """
        terms = self.equation_terms()
        units = dict(zip(self.state_names, self.state_units))
        lines = []
        for state in self.state_names:
            unit = units.get(state, "")
            if self.kind == "continuous":
                lhs, per = f"d{state}/dt", f"{unit}/s" if unit else "1/s"
            else:
                lhs, per = (
                    f"{state}[k+1] - {state}[k]",
                    f"{unit or 'units'} per {self.dt_s:g} s step; right side at step k",
                )
            if state in terms:
                lines.append(f"{lhs} = {_format_terms(terms[state], precision)}   [{per}]")
            elif state in self.shifts:
                lines.append(f"{state}[k+1] = {self.shifts[state]}[k]   (known shift, not learned)")
            elif state in self.kinematics:
                rate = self.kinematics[state]
                rhs = rate if self.kind == "continuous" else f"{self.dt_s:g}/2*({rate}[k] + {rate}[k+1])"
                lines.append(f"{lhs} = {rhs}   (known kinematics)")
        return lines

    def __repr__(self) -> str:
        nnz = int(np.count_nonzero(self.coef))
        return (
            f"Surrogate(system={self.model_name!r}, library={self.library!r}, kind={self.kind!r}, "
            f"dt_s={self.dt_s}, nonzero_terms={nnz})"
        )


def _rebuild_system(info: dict):
    """The system described by ``{"name", "source", "params"}`` (registry or file)."""
    from sindyc_ev.systems import rebuild_system

    system = rebuild_system(info)
    if system is not None:
        return system
    from sindyc_ev.systems import file_source

    spec = file_source(info)
    if spec is not None:
        raise IdentificationError(
            f"the system {info.get('name')!r} of this surrogate was defined in {spec}; a surrogate file never "
            f"runs code, so give that system explicitly: --system {spec} on the command line, "
            "surrogate.attach_system(system) in Python"
        )
    raise IdentificationError(
        f"the system {info.get('name')!r} this surrogate was identified from is neither registered nor loaded "
        "from a file; the surrogate can predict, but has no true model (default state, an application's energy, ...)"
    )


def _params_for(name: str, params):
    """Parameters of the registered system ``name`` in its own type: a system whose parameters are an
    object (the EV models' ``EVParams``) says so when built with them; a dict stays as given."""
    if params is None:
        return None
    from sindyc_ev.systems import SYSTEMS, make_system

    if name not in SYSTEMS:
        return params
    built = make_system(name, params).params
    return params if isinstance(built, Mapping) else built


def training_envelope(trajectories) -> dict:
    """``{name: (min, max)}`` of every state and input over ``trajectories`` (a Trajectory or a list).

    What :class:`Surrogate` stores as its :attr:`~Surrogate.envelope`.
    """
    trs = [trajectories] if hasattr(trajectories, "states") else list(trajectories)
    if not trs:
        raise IdentificationError("training_envelope needs at least one trajectory")
    out: dict[str, tuple[float, float]] = {}
    for tr in trs:
        for names, values in ((tr.state_names, tr.states), (tr.input_names, tr.inputs)):
            values = np.asarray(values, dtype=float)
            for j, name in enumerate(names):
                col = values[:, j][np.isfinite(values[:, j])]
                if col.size == 0:
                    continue
                lo, hi = float(col.min()), float(col.max())
                if name in out:
                    lo, hi = min(lo, out[name][0]), max(hi, out[name][1])
                out[name] = (lo, hi)
    return out


# -- expansion of the scaled features into raw monomials ---------------------------------------
def _trig_name(kind: str, freq: float, name: str, center: float, precision: int = 10) -> str:
    """``"sin(2*(v_mps - 12.3))"``: the factor ``sin(freq (x − center))`` of a raw variable."""
    arg = name if center == 0 else f"{name} {'-' if center > 0 else '+'} {abs(center):.{precision}g}"
    if freq == 1:
        return f"{kind}({arg})"
    return f"{kind}({freq:.{precision}g}*{arg if center == 0 else f'({arg})'})"


def _expand_feature(spec, k: int, variables, centers, scales) -> dict:
    """Feature ``k`` as ``{(powers tuple, function names tuple): coefficient}`` over raw variables.

    ``(q_j + o)^p`` with ``q_j = (x_j − μ_j)/σ_j`` is ``((x_j − a_j)/σ_j)^p``, ``a_j = μ_j − o σ_j``
    (0 for an uncentred variable), expanded by the binomial theorem.
    """
    n = len(variables)
    poly = {(0,) * n: 1.0}
    for j in np.flatnonzero(spec.powers[k]):
        p = int(spec.powers[k, j])
        sigma = float(scales[j])
        shift = float(centers[j]) - float(spec.offsets[k, j]) * sigma
        if abs(shift) <= 1e-12 * max(abs(float(centers[j])), sigma):
            shift = 0.0  # an uncentred variable: μ − (μ/σ)·σ is zero up to round-off
        uni = {i: comb(p, i) * (-shift) ** (p - i) / sigma**p for i in range(p + 1) if shift != 0.0 or i == p}
        new: dict[tuple[int, ...], float] = {}
        for key, c in poly.items():
            for i, ci in uni.items():
                kl = list(key)
                kl[j] += i
                kk = tuple(kl)
                new[kk] = new.get(kk, 0.0) + c * ci
        poly = new
    funcs = []
    for kind, freqs in (("sin", spec.sin_freq), ("cos", spec.cos_freq)):
        for j in np.flatnonzero(freqs[k]):
            funcs.append(_trig_name(kind, float(freqs[k, j]) / float(scales[j]), variables[j], float(centers[j])))
    gain = 1.0
    for j in np.flatnonzero(spec.smooth_exp[k]):
        # ((q + o)² + w²)^(a/2) = σ^-a ((x − s)² + (wσ)²)^(a/2), s = μ − oσ
        a, sigma = float(spec.smooth_exp[k, j]), float(scales[j])
        shift = float(centers[j]) - float(spec.offsets[k, j]) * sigma
        if abs(shift) <= 1e-12 * max(abs(float(centers[j])), sigma):
            shift = 0.0
        gain *= sigma**-a
        funcs.append(_smooth_name(variables[j], shift, float(spec.smooth_width[k, j]) * sigma, a))
    for row, tree in spec.expressions:  # an expression of the physical variables, kept as written
        if row == k:
            funcs.append(f"[{tree.text()}]")
    gain *= float(spec.gains[k])
    names = tuple(sorted(funcs))
    return {(key, names): gain * c for key, c in poly.items()}


def _smooth_name(name: str, shift: float, width: float, exponent: float, precision: int = 10) -> str:
    """``"(v_mps^2 + 0.25)^0.445"``: the factor ``((x − shift)² + width²)^(exponent/2)``."""
    base = name if shift == 0 else f"({name} {'-' if shift > 0 else '+'} {abs(shift):.{precision}g})"
    return f"({base}^2 + {width * width:.{precision}g})^{0.5 * exponent:.{precision}g}"


def _combine(features, coef_row, n: int, variables) -> list:
    """Σ_k coef_k · feature_k as sorted ``[(coefficient, {variable: power}), ...]``."""
    total: dict[tuple, float] = {}
    size: dict[tuple, float] = {}
    for k, c in enumerate(coef_row):
        if c == 0:
            continue
        for key, v in features[k].items():
            total[key] = total.get(key, 0.0) + c * v
            size[key] = size.get(key, 0.0) + abs(c * v)
    keep = [key for key in total if abs(total[key]) > 1e-12 * size[key]]
    keep.sort(key=lambda key: (sum(key[0]) + len(key[1]), tuple(-p for p in key[0]), key[1]))
    out = []
    for key in keep:
        powers, funcs = key
        mono = {variables[j]: int(p) for j, p in enumerate(powers) if p}
        mono.update({f: 1 for f in funcs})
        out.append((float(total[key]), mono))
    return out


def _format_terms(terms, precision: int) -> str:
    """``[(c, {var: p})]`` as ``"c1*x^2*y - c2*z + c0"`` (``"0"`` for none)."""
    text = ""
    for i, (c, mono) in enumerate(terms):
        factors = "*".join(v if p == 1 else f"{v}^{p}" for v, p in mono.items())
        mag = f"{abs(c):.{precision}g}"
        body = mag if not factors else f"{mag}*{factors}"
        text += ("-" if c < 0 else "") + body if i == 0 else (" - " if c < 0 else " + ") + body
    return text or "0"
