"""Where the user waits: ``sindyc-ev identify`` wall time against its own fit, against linear
OE / ARX / N4SID-like fits and plain pysindy on the same records, before and after, in one run.

Records: the shipped Cascaded Tanks (``sindyc_ev.data.cascaded_tanks``: 1024 samples at 4 s, the
lower tank's level ``h2_v`` as the one state, ``--fit one-step``, ``--test`` the benchmark's test
record, linear library), the EV quick data (``identify --quick``) and a synthetic EMPS-like log
at 1 kHz (25 000 samples: position and velocity of a mass on a spring with cubic damping, the
velocity learned, poly3). Each command runs in a fresh process, alternating the baseline tree
(``git archive`` of ``--baseline``) and this tree, ``--repeats`` times (medians); the wall is the
command's (Python start-up included), the child's CPU time beside it (the machine is shared: CPU
time is the steadier figure); both trees' package bytecode is written first, as an installed package has it. The
fit is ``validation.json``'s ``fit.fit_time_s``. This tree also runs
each command with ``--no-plots`` (``after_no_plots``), and ``import_floor`` is the wall of a fresh
process that only imports numpy, CasADi and pysindy — what every ``identify`` pays before its fit —
(``with_figures``: and matplotlib's pyplot, what one that draws its figures pays besides), run once per
repetition (at least three times per record) beside each record's commands, in their environment (each
record's own ``import_floor``, and over all records). Each
record's ``best_case_s`` is its floor plus its fit: the command's wall if everything else took no time,
beside the target 2 × fit + 1 s (``target_s``).

The peers, in this process on the same training records (median of 3): ARX(2, 2) by least
squares, linear output-error OE(2, 2) by ``scipy.optimize.least_squares`` on the simulation
error from the ARX start, an N4SID-like subspace fit (order 2, block rows 10) and plain
``pysindy.SINDy`` (poly2, STLSQ 0.01) on midpoint-free finite differences. On the EV data (two
states, two inputs) ARX is the one-step least squares ``x[k+1] = A x[k] + B u[k]`` and OE/N4SID
are left out.

The QP and NMPC steps against their bare solves are measured by ``bench_qp.py --vs-solver``; its
``results/qp_vs_solver.json`` is copied into the result under ``qp_vs_solver``.

    .venv/bin/python benchmarks/bench_user_path.py [--baseline REV] [--repeats 2] [--skip-emps]

Saves ``benchmarks/results/user_path.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _trees import compile_tree  # noqa: E402 - benchmarks/_trees.py

OUT = ROOT / "benchmarks" / "results" / "user_path.json"
BASELINE = "2769e42"

SYSTEMS = """
from sindyc_ev.system import System
tanks = System("tanks_h2", states=[("h2_v", "V")], inputs=[("u_v", "V")], rhs=None)
emps = System("emps_like", states=[("q_m", "m"), ("v_mps", "m/s")], inputs=[("u_v", "V")], rhs=None,
              kinematics={"q_m": "v_mps"})
"""


def write_records(folder: Path) -> dict:
    """The CSV logs and the system file of the three records; returns their arrays for the peers."""
    from sindyc_ev.data import cascaded_tanks

    (folder / "systems.py").write_text(SYSTEMS)
    b = cascaded_tanks()
    arrays = {}
    for name, rec in (("train", b.train), ("test", b.test)):
        t = rec.time_s - rec.time_s[0]
        table = np.column_stack([t, rec.y[:, 0], rec.u[:, 0]])
        np.savetxt(folder / f"tanks_{name}.csv", table, delimiter=",", header="t_s,h2_v,u_v", comments="")
        arrays[f"tanks_{name}"] = (float(t[1] - t[0]), rec.y[:, :1], rec.u[:, :1])
    rng = np.random.default_rng(0)
    dt, n = 1e-3, 25_000
    u = np.repeat(rng.uniform(-1, 1, n // 200 + 1), 200)[:n]
    x = np.zeros((n, 2))
    for k in range(n - 1):
        q, v = x[k]
        x[k + 1] = [q + dt * v, v + dt * (-4.0 * q - 1.5 * v - 0.8 * v**3 + 2.0 * u[k])]
    x[:, 0] += rng.normal(0, 1e-4, n)
    x[:, 1] += rng.normal(0, 1e-3, n)
    t = np.arange(n) * dt
    np.savetxt(
        folder / "emps1k.csv", np.column_stack([t, x, u]), delimiter=",", header="t_s,q_m,v_mps,u_v", comments=""
    )
    arrays["emps"] = (dt, x[: int(0.8 * n), 1:], u[: int(0.8 * n), None])
    return arrays


def commands(folder: Path, skip_emps: bool) -> dict:
    tanks = [
        "--csv", str(folder / "tanks_train.csv"), "--test", str(folder / "tanks_test.csv"),
        "--system", f"{folder / 'systems.py'}:tanks", "--fit", "one-step", "--library", "linear",
        "--max-validation-nrmse", "inf",
    ]  # fmt: skip
    cases = {"cascaded_tanks": tanks, "ev_quick": ["--quick"]}
    if not skip_emps:
        cases["emps_like_1khz"] = [
            "--csv", str(folder / "emps1k.csv"), "--system", f"{folder / 'systems.py'}:emps",
            "--fit", "one-step", "--library", "poly3",
        ]  # fmt: skip
    return cases


def _env(tree: Path) -> dict:
    """The environment of the commands on ``tree`` (and of the import floors beside them)."""
    return dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")


def run_identify(tree: Path, argv: list, out: Path) -> dict:
    """One ``sindyc-ev identify`` in a fresh process on ``tree``: wall, child CPU, fit and timing."""
    env = _env(tree)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "sindyc_ev", "identify", *argv, "--out", str(out), "--force"],
        env=env,
        capture_output=True,
        text=True,
        cwd=tree,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"identify failed on {tree}: {proc.stderr.strip()[-400:]}")
    report = json.loads((out / "validation.json").read_text())
    return {
        "wall_s": wall,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "fit_s": report["fit"]["fit_time_s"],
        "timing": report.get("timing"),
        "threshold": report["fit"]["threshold"],
        "equation_terms": report.get("equation_terms"),
        "test_free_run": report.get("free_run", {}).get("test"),
        "validation_mean_window": report["headline"] and report["metrics"]["sindyc"]["validation"]["mean"]["window"],
    }


IMPORT_FLOOR = "import numpy, casadi, pysindy"  # what every identify loads before its first fit
#: ... and what one that draws its figures (the default) loads besides: matplotlib on its Agg back end
IMPORT_FLOOR_FIGURES = IMPORT_FLOOR + ", matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot"


def _import_wall(code: str) -> float:
    """Wall of a fresh ``python -c code`` in the environment and folder of this tree's commands."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=_env(ROOT), cwd=ROOT)
    return time.perf_counter() - t0


#: Import floors taken beside each record's commands at least this many times (a record run once still gets a
#: median of several)
FLOOR_SAMPLES_MIN = 3


def import_floor(walls: dict) -> dict:
    """The import floors from their walls (``{code: [s, ...]}``, fresh ``python -c code`` processes run beside the
    commands, medians): ``wall_s`` of :data:`IMPORT_FLOOR`, the part of identify's wall no change of this project
    removes while the fit is pysindy's (pysindy loads scikit-learn and SciPy); ``with_figures``: of
    :data:`IMPORT_FLOOR_FIGURES`, for a command that draws its figures."""
    return {
        "command": f"python -c {IMPORT_FLOOR!r}",
        "wall_s": statistics.median(walls[IMPORT_FLOOR]),
        "with_figures": {
            "command": f"python -c {IMPORT_FLOOR_FIGURES!r}",
            "wall_s": statistics.median(walls[IMPORT_FLOOR_FIGURES]),
        },
    }


def best_cases(summary: dict, floor: dict) -> None:
    """A record's best case beside its target, in place: the command if all but its imports and its fit took no
    time (the import floor measured beside its runs, with matplotlib for ``after``, which draws figures, plus
    ``fit_s``). A best case above 2 × fit + 1 s says no change of this project's code meets the target on this
    machine while the fit is pysindy's."""
    for label, imports in (("after", floor["with_figures"]["wall_s"]), ("after_no_plots", floor["wall_s"])):
        r = summary[label]
        r["best_case_s"] = imports + r["fit_s"]
        r["target_s"] = 2.0 * r["fit_s"] + 1.0
        r["best_case_meets_2x_fit_plus_1s"] = r["best_case_s"] <= r["target_s"]


# -- peers ------------------------------------------------------------------------------------------
def _lagged(y, u, na, nb):
    n0 = max(na, nb)
    cols = [-y[n0 - i : len(y) - i] for i in range(1, na + 1)] + [u[n0 - i : len(u) - i] for i in range(1, nb + 1)]
    return np.column_stack(cols), y[n0:]


def arx(y, u, na=2, nb=2):
    """ARX(na, nb): y[k] + a1 y[k-1] + ... = b1 u[k-1] + ... + c, by least squares; (a, b, c)."""
    phi, target = _lagged(y[:, 0], u[:, 0], na, nb)
    phi = np.column_stack([phi, np.ones(len(target))])
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    return np.r_[1.0, theta[:na]], np.r_[0.0, theta[na : na + nb]], theta[-1]


def simulate_lti(a, b, c, u, y0):
    from scipy.signal import lfilter

    # the constant enters as an input of value 1 through 1 / A(q)
    y = lfilter(b, a, u[:, 0]) + lfilter([c], a, np.ones(len(u)))
    return y + (y0 - y[0])


def oe(y, u, na=2, nb=2):
    """Output error: the ARX polynomials refined on the free-run error (scipy least_squares)."""
    from scipy.optimize import least_squares

    a0, b0, c0 = arx(y, u, na, nb)
    p0 = np.r_[a0[1:], b0[1:], c0]

    def resid(p):
        with np.errstate(all="ignore"):
            e = simulate_lti(np.r_[1.0, p[:na]], np.r_[0.0, p[na : na + nb]], p[-1], u, y[0, 0]) - y[:, 0]
        return np.where(np.isfinite(e), e, 1e6)  # an unstable trial step: a large error, not NaN

    return least_squares(resid, p0, method="lm").x


def n4sid_like(y, u, order=2, rows=10):
    """A subspace fit (past/future block Hankel matrices, oblique-projection-free MOESP form):
    the state sequence from an SVD, then (A, B, C, D) by least squares."""
    y, u = y[:, 0], u[:, 0]
    n = len(y) - 2 * rows + 1

    def hankel(s, start):
        return np.array([s[start + i : start + i + n] for i in range(rows)])

    up, uf, yp, yf = hankel(u, 0), hankel(u, rows), hankel(y, 0), hankel(y, rows)
    wp = np.vstack([up, yp])
    # project the future outputs onto the past, orthogonally to the future inputs (Π = I − Ufᵀ(UfUfᵀ)⁻¹Uf
    # applied without forming the n × n matrix)
    g = np.linalg.pinv(uf @ uf.T)

    def perp(m):
        return m - (m @ uf.T) @ g @ uf

    yfp, wpp = perp(yf), perp(wp)
    o = (yfp @ wpp.T) @ np.linalg.pinv(wpp @ wpp.T) @ wp
    uu, s, _ = np.linalg.svd(o, full_matrices=False)
    gamma = uu[:, :order] * np.sqrt(s[:order])
    x = np.linalg.pinv(gamma) @ o
    xs, xn = x[:, :-1], x[:, 1:]
    reg = np.vstack([xs, uf[0, :-1]])
    ab = xn @ np.linalg.pinv(reg)
    cd = yf[0, :-1] @ np.linalg.pinv(reg)
    return ab, cd


def plain_pysindy(x, u, dt):
    import warnings

    import pysindy as ps

    model = ps.SINDy(feature_library=ps.PolynomialLibrary(degree=2), optimizer=ps.STLSQ(threshold=0.01))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(x, t=dt, u=u)
    return model


def _median_time(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def peers(arrays, ev_train) -> dict:
    out = {}
    for name, key in (("cascaded_tanks", "tanks_train"), ("emps_like_1khz", "emps")):
        dt, y, u = arrays[key]
        out[name] = {
            "arx_s": _median_time(lambda y=y, u=u: arx(y, u)),
            "oe_s": _median_time(lambda y=y, u=u: oe(y, u)),
            "n4sid_like_s": _median_time(lambda y=y, u=u: n4sid_like(y, u)),
            "pysindy_s": _median_time(lambda y=y, u=u, dt=dt: plain_pysindy(y, u, dt)),
        }
    if ev_train is not None:
        x = np.vstack([tr.states[:-1] for tr in ev_train])
        xn = np.vstack([tr.states[1:] for tr in ev_train])
        u = np.vstack([tr.inputs[:-1] for tr in ev_train])
        dt = float(ev_train[0].time_s[1] - ev_train[0].time_s[0])
        out["ev_quick"] = {
            "arx_s": _median_time(lambda: np.linalg.lstsq(np.hstack([x, u, np.ones((len(x), 1))]), xn, rcond=None)),
            "pysindy_s": _median_time(lambda: [plain_pysindy(tr.states[:, 1:], tr.inputs, dt) for tr in ev_train[:1]]),
        }
    return out


def _ev_quick_train():
    from sindyc_ev.cli import build_parser
    from sindyc_ev.cli.identify_data import dataset_of

    args = build_parser().parse_args(["identify", "--quick", "--out", "unused"])
    args.dt = 1.0 if args.dt is None else args.dt
    return dataset_of(args).trajectories("train")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default=BASELINE, help="git revision of the 'before' tree (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--skip-emps", action="store_true", help="leave out the 25 000-sample log (the slow one)")
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        base = tmp / "baseline"
        base.mkdir()
        subprocess.run(f"git -C {ROOT} archive {args.baseline} | tar -x -C {base}", shell=True, check=True)  # noqa: S602 - fixed command on our own repository
        for tree in (base, ROOT):  # both trees' bytecode, as an installed package has it (see compile_tree)
            compile_tree(tree)
        arrays = write_records(tmp)
        cases = commands(tmp, args.skip_emps)
        rows: dict = {}
        all_walls: dict = {IMPORT_FLOOR: [], IMPORT_FLOOR_FIGURES: []}
        for case, argv_case in cases.items():
            reps = 1 if case == "emps_like_1khz" else args.repeats
            runs: dict = {"before": [], "after": [], "after_no_plots": []}
            walls: dict = {IMPORT_FLOOR: [], IMPORT_FLOOR_FIGURES: []}
            per_rep = -(-FLOOR_SAMPLES_MIN // reps)  # (ceil)
            for r in range(reps):
                for _ in range(per_rep):  # the floors beside the commands: the machine's speed drifts
                    for code, w in walls.items():
                        w.append(_import_wall(code))
                        all_walls[code].append(w[-1])
                for label, tree, extra in (
                    ("before", base, []),
                    ("after", ROOT, []),
                    ("after_no_plots", ROOT, ["--no-plots"]),
                ):
                    res = run_identify(tree, [*argv_case, *extra], tmp / f"out_{case}_{label}")
                    runs[label].append(res)
                    print(
                        f"{case:16s} {label:6s} #{r}: wall {res['wall_s']:6.2f} s, cpu {res['cpu_s']:6.2f} s, fit {res['fit_s']:6.2f} s"
                    )
            summary = {}
            for label, rs in runs.items():
                summary[label] = {k: statistics.median(x[k] for x in rs) for k in ("wall_s", "cpu_s", "fit_s")} | {
                    "timing": rs[-1]["timing"],
                    "threshold": rs[-1]["threshold"],
                }
                s = summary[label]
                s["wall_over_fit"] = s["wall_s"] / s["fit_s"]
                s["meets_2x_fit_plus_1s"] = s["wall_s"] <= 2.0 * s["fit_s"] + 1.0
            summary["same_threshold"] = runs["before"][-1]["threshold"] == runs["after"][-1]["threshold"]
            summary["same_equations"] = runs["before"][-1]["equation_terms"] == runs["after"][-1]["equation_terms"]
            summary["validation_window_nrmse"] = {
                label: runs[label][-1]["validation_mean_window"] for label in ("before", "after")
            }
            summary["wall_ratio_after_before"] = summary["after"]["wall_s"] / summary["before"]["wall_s"]
            summary["no_plots_same_equations"] = (
                runs["after_no_plots"][-1]["equation_terms"] == runs["after"][-1]["equation_terms"]
            )
            summary["import_floor"] = import_floor(walls)
            best_cases(summary, summary["import_floor"])
            rows[case] = summary
        peer = peers(arrays, _ev_quick_train())
        floor = import_floor(all_walls)
    qp_path = ROOT / "benchmarks" / "results" / "qp_vs_solver.json"
    result = {
        "benchmark": "identify wall vs its fit, peers and before/after (bench_user_path.py)",
        "baseline": args.baseline,
        "repeats": args.repeats,
        "targets": {
            "wall_le_2x_fit_plus_1s": True,
            "cascaded_tanks_wall_s": 3.0,
            "emps_1khz_wall_s": 10.0,
        },
        "identify": rows,
        "import_floor": floor,
        "peers_s": peer,
        "qp_vs_solver": json.loads(qp_path.read_text()) if qp_path.exists() else None,
        "qp_vs_solver_source": "benchmarks/bench_qp.py --vs-solver",
        "load_average": os.getloadavg(),
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
    }
    print()
    print(
        f"{'record':16s} {'before wall':>11s} {'after wall':>10s} {'no plots':>8s} {'after cpu':>9s} "
        f"{'after fit':>9s}  peers (s)"
    )
    for case, s in rows.items():
        p = peer.get(case, {})
        print(
            f"{case:16s} {s['before']['wall_s']:11.2f} {s['after']['wall_s']:10.2f} "
            f"{s['after_no_plots']['wall_s']:8.2f} {s['after']['cpu_s']:9.2f} "
            f"{s['after']['fit_s']:9.2f}  " + ", ".join(f"{k[:-2]} {v:.3f}" for k, v in p.items())
        )
    print(f"import floor ({floor['command']}): {floor['wall_s']:.2f} s")
    print(f"import floor with figures ({floor['with_figures']['command']}): {floor['with_figures']['wall_s']:.2f} s")
    for case, s in rows.items():
        for label in ("after", "after_no_plots"):
            r = s[label]
            print(
                f"{case:16s} {label:14s} wall {r['wall_s']:5.2f} s, target 2 × fit + 1 s = {r['target_s']:5.2f} s: "
                f"{'met' if r['meets_2x_fit_plus_1s'] else 'missed'}; best case (imports + fit) {r['best_case_s']:5.2f} s: "
                f"{'reachable' if r['best_case_meets_2x_fit_plus_1s'] else 'not reachable with these imports'}"
            )
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(result, indent=2, default=float) + "\n")
    print(f"saved {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
