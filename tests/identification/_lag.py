"""A first-order lag (x_v driven by u_v, 4-s samples) and its logs: the small measured system the
issue-23 tests of ``identify --csv``, ``evaluate`` and data-only systems share."""

import math

import numpy as np

from sindyc_ev import System

TAU_S, DT_S = 40.0, 4.0


def _rhs(x, u, p):
    return [(u[0] - x[0]) / p["tau"]]


lag = System(
    "lag1",
    states=[("x_v", "V")],
    inputs=[("u_v", "V")],
    rhs=_rhs,
    params={"tau": TAU_S},
    state_bounds={"x_v": (-5.0, 5.0)},
    input_bounds={"u_v": (-2.0, 2.0)},
    x0=[0.0],
)
SPEC = f"{__file__}:lag"


def write_log(path, t, cols):
    """A CSV log: ``t_s`` and the named columns."""
    names = list(cols)
    rows = np.column_stack([t] + [cols[n] for n in names])
    path.write_text("t_s," + ",".join(names) + "\n" + "".join(",".join(f"{v:.12g}" for v in r) + "\n" for r in rows))
    return path


def lag_log(path, n, seed):
    """A log of the lag driven by random steps held 5 samples, exact ZOH discretisation."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-2.0, 2.0, n // 5 + 1), 5)[:n]
    a = math.exp(-DT_S / TAU_S)
    x = np.zeros(n)
    for k in range(n - 1):
        x[k + 1] = a * x[k] + (1.0 - a) * u[k]
    return write_log(path, DT_S * np.arange(n), {"u_v": u, "x_v": x})


def identify_argv(spec, train, test, out, *flags):
    """``identify`` of ``spec`` on one training and one test log, the linear library, no ensemble."""
    argv = ["identify", "--system", spec, "--csv", str(train), "--test", str(test)]
    return [*argv, "--library", "linear", "--ensemble", "0", *flags, "--out", str(out)]
