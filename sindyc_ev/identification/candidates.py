"""The threshold sweep's candidates scored together: one rollout for all of them.

Every candidate of a sweep is the same :class:`~.surrogate.Surrogate` (library, scaling, known
physics) with other coefficients. :class:`CandidateStack` stacks them along the batch axis: the
library Θ is evaluated once over every candidate's states (element-wise, so each row is the number
the candidate alone would get) and each block of rows is multiplied by its own coefficients. Ten
candidates' free runs over a 5000-sample validation record then cost one Python loop of 5000 steps
instead of ten (on long records of a library with a CasADi form, each candidate's free run is its own
compiled loop, :mod:`.rollout`, cheaper still). :func:`evaluate_candidates` returns, per candidate, what
:func:`~.metrics.evaluate` returns for it alone.
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.identification.metrics import NRMSE_DEFINITION, _full, _group, _mean_group
from sindyc_ev.identification.rollout import COMPILED_MIN_STEPS, rollout, stepper

__all__ = ["CandidateStack", "evaluate_candidates", "score_candidates"]


class CandidateStack:
    """Surrogates that differ only in their coefficients, stepped as one predictor.

    The batch axis of ``rhs``/``step`` holds ``n`` equal blocks, block ``c`` the states of
    candidate ``c``. Everything else (names, ``kind``, ``dt_s``, ``substeps``, bounds) is the first
    candidate's.
    """

    def __init__(self, members):
        self.members = list(members)
        first = self.members[0]
        self._first = first
        self._coef = np.stack([np.asarray(m.coef, dtype=float) for m in self.members])  # (n, n_learned, n_features)

    def __getattr__(self, name):
        if name.startswith("__") or name in ("members", "_first", "_coef"):
            raise AttributeError(name)
        return getattr(self._first, name)

    def __len__(self) -> int:
        return len(self.members)

    def _evaluate(self, x, u):
        s = self._first
        x, u = s._check_xu(x, u)
        x, u = s._broadcast(x, u)
        theta = s._features(x, u)
        n = len(self.members)
        blocks = theta.reshape((n, -1, 1, theta.shape[-1]))
        # Θ ξ as an element-wise product summed along the features: each row's sum runs in the same
        # order whatever the number of rows (a BLAS product blocks rows, so its last bits depend on
        # how many there are) — the same numbers for any stack, chunking, jobs or cluster
        learned = np.add.reduce(blocks * self._coef[:, None], axis=-1).reshape(theta.shape[:-1] + (-1,))
        return s._assemble(x, u, learned)

    def rhs(self, x, u):
        if self.kind == "discrete":
            x = np.asarray(x, dtype=float)
            return (self.step(x, u) - x) / self.dt_s
        return self._evaluate(x, u)

    def step(self, x, u, dt_s=None, substeps=None):
        if self.kind != "discrete":
            return self._first.step.__func__(self, x, u, dt_s, substeps)
        xn = self._evaluate(x, u)
        s = self._first
        return s.project(xn) if s.projects_steps and s.enforced_bounds else xn


def _tile(a: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([a] * n, axis=0)


def evaluate_candidates(
    stack: CandidateStack, trajectories, *, window_s: float = 20.0, full: bool = True, per_trajectory: bool = True
) -> list[dict]:
    """:func:`~.metrics.evaluate` of every candidate of ``stack`` on ``trajectories``, one list entry each."""
    from sindyc_ev.errors import UsageError

    n = len(stack)
    names = tuple(stack.learned_state_names)
    li = [list(stack.state_names).index(s) for s in names]
    step = stepper(stack)
    dt = stack.dt_s
    w = int(round(window_s / dt))
    parts: list[list] = [[] for _ in range(n)]
    for label, traj in trajectories:
        if not np.allclose(np.diff(traj.time_s), dt, rtol=1e-9, atol=1e-9):
            raise UsageError(f"trajectory {label!r} is not sampled at the predictor's dt = {dt} s")
        x, u = _full(traj, stack)
        with np.errstate(over="ignore", invalid="ignore"):
            s = step(_tile(x[:-1], n), _tile(u[:-1], n))
            one = np.where(np.isfinite(s), s, np.nan).reshape((n, x.shape[0] - 1, -1))
        starts = np.arange(0, x.shape[0] - w, w)
        if starts.size == 0:
            raise UsageError(f"a trajectory of {x.shape[0]} samples is shorter than one window of {w} steps")
        idx = starts[:, None] + np.arange(w + 1)[None]
        true = x[idx]
        wp = rollout(step, _tile(true[:, 0], n), _tile(u[idx[:, :-1]], n)).reshape((n,) + true.shape)
        fp = _free_runs(stack, step, x[0], u[:-1]) if full else None
        for c in range(n):
            parts[c].append(
                (label, x[:, li], one[c][:, li], wp[c][..., li], true[..., li], None if fp is None else fp[c][:, li])
            )
    out = []
    for c in range(n):
        per = {p[0]: _group([p], names, full) for p in parts[c]}
        res = {
            "mean": _mean_group(list(per.values())),
            "pooled": _group(parts[c], names, full),
            "window_s": float(window_s),
            "dt_s": float(dt),
            "definition": NRMSE_DEFINITION,
        }
        if per_trajectory:
            res["trajectories"] = per
        out.append(res)
    return out


def _free_runs(stack: CandidateStack, step, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Every candidate's free run from ``x0`` under ``u``: shape (n, n_steps + 1, n_states).

    A long record of a compilable library runs each candidate through its own compiled loop
    (:class:`~.rollout.Stepper`: a handful of µs per step against one stacked numpy loop whose every
    step costs tens of µs); otherwise the stack's numpy loop."""
    n = len(stack)
    if u.shape[0] >= COMPILED_MIN_STEPS:
        first = stepper(stack.members[0])
        if first.compilable:
            steps = [first] + [stepper(m) for m in stack.members[1:]]
            return np.stack([rollout(s, x0, u) for s in steps])
    return rollout(step, _tile(x0[None], n), np.broadcast_to(u, (n,) + u.shape))


def score_candidates(members, trajectories, *, window_s: float, selection: str) -> list[float]:
    """The estimator's selection score of each candidate (lower is better, ``inf`` if diverged).

    ``selection`` as :class:`~.estimator.SINDyCEstimator`: ``"window"`` the mean over learned states
    of the pooled window NRMSE; ``"full"`` of the per-trajectory mean free-run NRMSE;
    ``"window+full"`` of their average.
    """
    if not members:
        return []
    unique: dict[bytes, int] = {}  # equal coefficients (a plateau of the sweep): scored once, equal scores
    which = [unique.setdefault(np.asarray(m.coef, dtype=float).tobytes(), len(unique)) for m in members]
    firsts = [members[which.index(k)] for k in range(len(unique))]
    results = evaluate_candidates(
        CandidateStack(firsts), trajectories, window_s=window_s, full=selection != "window", per_trajectory=False
    )
    results = [results[k] for k in which]
    scores = []
    for res in results:
        if selection == "window":
            vals = [v["nrmse"] for v in res["pooled"]["window"].values()]
        else:
            g = res.get("mean", res["pooled"])
            if selection == "full":
                vals = [g["full"][s]["nrmse"] for s in g["full"]]
            else:
                vals = [0.5 * (g["window"][s]["nrmse"] + g["full"][s]["nrmse"]) for s in g["window"]]
        scores.append(float(np.mean(vals)) if np.all(np.isfinite(vals)) else float("inf"))
    return scores
