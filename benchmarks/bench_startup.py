"""Start-up cost of the command line and of loading a surrogate (issue 13, item 3), before and after.

Run::

    .venv/bin/python benchmarks/bench_startup.py [--before PATH] [--repeats 7] [--results PATH]

Each measurement is a fresh interpreter (``python -X importtime`` is not used: wall clock of the
whole process, as a user waits for it), repeated and interleaved between the code trees compared:
this checkout and, with ``--before PATH``, another source tree of sindyc-ev (e.g. a worktree of an
older commit: ``git worktree add /tmp/oldrel 746c9a3``), put first on ``PYTHONPATH``. Measured:
``sindyc-ev --help`` (``python -m sindyc_ev --help`` for the tree), ``sindyc-ev mpc --help``, and
``from sindyc_ev.identification.export import load_surrogate`` followed by ``load_surrogate`` and one
``step`` of a saved linear surrogate, plus the heavy modules each left in ``sys.modules``.
Prints medians and ratios and writes ``benchmarks/results/startup.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _trees import compile_tree  # noqa: E402 - benchmarks/_trees.py

OUT = ROOT / "benchmarks" / "results" / "startup.json"
HEAVY = ("pysindy", "sklearn", "cvxpy", "casadi", "scipy", "matplotlib", "osqp")


def _surrogate(folder: Path) -> Path:
    from sindyc_ev.ev.data import small_dataset_path
    from sindyc_ev.identification import SINDyCEstimator, load_dataset, save_surrogate

    ds = load_dataset(small_dataset_path())
    est = SINDyCEstimator(library="linear").fit(ds.trajectories("train"), validation=ds.trajectories("validation"))
    return save_surrogate(est.surrogate_, folder / "surrogate.json")


def _cases(surrogate: Path) -> dict:
    probe = f"import sys; print('HEAVY=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))"
    return {
        "help": "import sys; sys.argv = ['sindyc-ev', '--help']\nfrom sindyc_ev.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n" + probe,
        "mpc_help": "from sindyc_ev.cli import main\ntry:\n    main(['mpc', '--help'])\nexcept SystemExit:\n"
        "    pass\n" + probe,
        "load_surrogate_step": f"from sindyc_ev.identification.export import load_surrogate\n"
        f"s = load_surrogate({str(surrogate)!r}); s.step([0.0, 10.0, 80.0], [500.0, 0.0])\n" + probe,
    }


def _run(code: str, tree: Path | None, cwd: Path) -> tuple[float, list[str]]:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=cwd, timeout=300)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    line = [s for s in out.stdout.splitlines() if s.startswith("HEAVY=")][-1]
    return wall, [m for m in line[6:].split(",") if m]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, default=None, help="another sindyc-ev source tree to compare with")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    trees = {"after": ROOT}
    if args.before is not None:
        trees = {"before": args.before.resolve(), "after": ROOT}
    for path in trees.values():  # each tree's bytecode, as an installed package has it
        compile_tree(path)
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        cases = _cases(_surrogate(cwd))
        times = {t: {c: [] for c in cases} for t in trees}
        heavy = {t: {} for t in trees}
        for _ in range(args.repeats):  # interleaved: every case of every tree in each round
            for case, code in cases.items():
                for tree, path in trees.items():
                    wall, mods = _run(code, path, cwd)
                    times[tree][case].append(wall)
                    heavy[tree][case] = mods
    res = {"repeats": args.repeats, "trees": {k: str(v) for k, v in trees.items()}, "cases": {}}
    print(f"{'case':22s}" + "".join(f"{t + ' median s':>18s}" for t in trees) + ("   ratio" if len(trees) > 1 else ""))
    for case in cases:
        med = {t: statistics.median(times[t][case]) for t in trees}
        entry = {t: {"median_s": med[t], "all_s": times[t][case], "heavy_modules": heavy[t][case]} for t in trees}
        line = f"{case:22s}" + "".join(f"{med[t]:18.3f}" for t in trees)
        if "before" in med:
            entry["after_over_before"] = med["after"] / med["before"]
            line += f"{entry['after_over_before']:8.2f}"
        res["cases"][case] = entry
        print(line + "   heavy after: " + (",".join(heavy["after"][case]) or "none"))
    args.results.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
