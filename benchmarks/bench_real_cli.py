"""The whole ``sindyc-ev identify`` on the real benchmarks, as a user runs it: timings and test RMSE.

Only the System file (:mod:`sindyc_ev.data.systems`, shipped) and the logs are given — the README's
commands, no tuning flags::

    sindyc-ev identify --system .../sindyc_ev/data/systems.py:tanks --csv est.csv --test val.csv --out DIR
    sindyc-ev identify --system .../sindyc_ev/data/systems.py:emps  --csv emps.csv --test pulses.csv --out DIR

Each command runs in a child process (``--repeat`` times); the script records its exit status, the wall
seconds and the child's CPU seconds (user + system; the machine may be shared, so CPU seconds are the
steadier figure; medians over the repeats), and the free-run test RMSE that ``validation.json`` holds
(the benchmark's unit: V, mm) beside the protocol's best number in ``benchmarks/results/real.json``
(``bench_real.py``) and the ratio of the two. The logs are at the records' own step (EMPS at 1 kHz);
the test RMSE is the one ``identify`` computes (``n_init`` samples from ``--init-window``, default 5
with latent states) — for EMPS the official ``n_init`` 20 is passed with ``--init-window 20``, the only
flag, which sets the protocol, not the fit.

Usage::

    python benchmarks/bench_real_cli.py [--emps DIR] [--repeat 1] [--jit] [--serial] [--baseline REV]

``--jit`` also runs each command with ``--jit`` twice, the compile cache a fresh folder: the first run
compiles the NLPs' functions, the second loads them (``jit`` in the result: walls and the test RMSE,
which must be the interpreted run's to the last digit).

``--baseline REV`` runs each command on that commit's tree too (its own ``sindyc_ev/data/systems.py``),
alternating with this checkout's, ``--repeat`` times each (``baseline`` in the result: both trees' walls and CPU
seconds, the paired ratios this / baseline and their medians, and both test RMSEs).

``--serial`` runs each command with ``--jobs 1`` too (the NLP's shooting segments on one thread instead of
every core), alternating with the default run, ``--repeat`` times each (``serial`` in the result: walls, the
ratio of the medians, and the test RMSE, which must be the default run's to the last digit).

Writes ``benchmarks/results/real_cli.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _trees import ROOT, compile_tree, extract  # benchmarks/_trees.py (this script's folder is on sys.path)

from sindyc_ev.data import cascaded_tanks, emps

RESULTS = Path(__file__).resolve().parent / "results" / "real_cli.json"
BEST = Path(__file__).resolve().parent / "results" / "real.json"
TIME_TARGET_S = {"cascaded_tanks": 30.0, "emps": 60.0}


def _child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(cmd: list[str], env, cwd: Path) -> tuple[int, float, float, str]:
    c0, t0 = _child_cpu_s(), time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    return p.returncode, time.perf_counter() - t0, _child_cpu_s() - c0, (p.stdout + p.stderr)[-2000:]


def measure(name, system_name, bench, extra, repeat, workdir: Path, env=None, tag: str = "", tree=None) -> dict:
    """``repeat`` runs of the command on source tree ``tree`` (default: this checkout's), its own System file.

    The child imports the tree's package (``PYTHONPATH``) and runs in ``workdir``: a command started in a
    checkout would import that checkout's package first (``python -m`` puts its folder before ``PYTHONPATH``).
    """
    train_csv, test_csv = bench.write_csv(workdir / name)
    tree = ROOT if tree is None else tree
    spec = f"{tree / 'sindyc_ev' / 'data' / 'systems.py'}:{system_name}"
    env = dict(os.environ if env is None else env, PYTHONPATH=str(tree))
    runs = []
    for k in range(repeat):
        out = workdir / f"{name}{tag}_run{k}"
        cmd = [sys.executable, "-m", "sindyc_ev", "identify", "--system", spec, "--csv", str(train_csv)]
        cmd += ["--test", str(test_csv), *extra, "--out", str(out)]
        rc, wall, cpu, tail = _run(cmd, env, workdir)
        rmse = None
        if rc == 0:
            rep = json.loads((out / "validation.json").read_text())
            metrics = next(iter(rep["free_run"]["test"].values()))
            rmse = float(next(iter(metrics["rmse"].values()))) * bench.score_factor
        runs.append({"exit": rc, "wall_s": wall, "cpu_s": cpu, "test_rmse": rmse, "output_tail": tail})
    rmses = [r["test_rmse"] for r in runs if r["test_rmse"] is not None]
    med = statistics.median(rmses) if rmses else None
    return {
        "command": " ".join(
            ["sindyc-ev identify --system", f"sindyc_ev/data/systems.py:{system_name}", "--csv", "train.csv"]
            + ["--test", "test.csv", *extra, "--out", "DIR"]
        ),
        "runs": runs,
        "median_wall_s": statistics.median(r["wall_s"] for r in runs),
        "median_cpu_s": statistics.median(r["cpu_s"] for r in runs),
        "time_target_s": TIME_TARGET_S[name],
        "test_rmse": med,
        "unit": bench.score_unit,
    }


def measure_jit(name, system_name, bench, extra, workdir: Path, interpreted: dict) -> dict:
    """The same command with ``--jit`` twice, its compile cache a fresh folder (``SINDYC_EV_CACHE_DIR``): the
    first run compiles the NLPs' functions, the second loads them; the test RMSE must be the interpreted one."""
    env = dict(os.environ, SINDYC_EV_CACHE_DIR=str(workdir / f"cache_{name}"))
    r = measure(name, system_name, bench, [*extra, "--jit"], 2, workdir, env=env, tag="_jit")
    first, cached = r["runs"]
    return {
        "command": r["command"],
        "first_wall_s": first["wall_s"],
        "first_cpu_s": first["cpu_s"],
        "cached_wall_s": cached["wall_s"],
        "cached_cpu_s": cached["cpu_s"],
        "exits": [first["exit"], cached["exit"]],
        "test_rmse": [first["test_rmse"], cached["test_rmse"]],
        "same_test_rmse_as_interpreted": first["test_rmse"] == cached["test_rmse"] == interpreted.get("test_rmse"),
    }


def _merged(results: list[dict]) -> dict:
    """One-run results of the same command (:func:`measure`, ``repeat`` 1) as one: their runs, the medians."""
    out = dict(results[0])
    out["runs"] = [r["runs"][0] for r in results]
    out["median_wall_s"] = statistics.median(r["wall_s"] for r in out["runs"])
    out["median_cpu_s"] = statistics.median(r["cpu_s"] for r in out["runs"])
    rmses = [r["test_rmse"] for r in out["runs"] if r["test_rmse"] is not None]
    out["test_rmse"] = statistics.median(rmses) if rmses else None
    return out


def measure_with_serial(name, system_name, bench, extra, repeat, workdir: Path) -> dict:
    """The command as given and with ``--jobs 1``, alternating, ``repeat`` times each."""
    both: dict = {"default": [], "serial": []}
    for k in range(repeat):
        for tag, more in (("default", []), ("serial", ["--jobs", "1"])):
            both[tag].append(measure(name, system_name, bench, [*extra, *more], 1, workdir, tag=f"_{tag}{k}"))
    out = _merged(both["default"])
    ser = [r["runs"][0] for r in both["serial"]]
    out["serial"] = {
        "command": both["serial"][0]["command"],
        "runs": [{k: v for k, v in r.items() if k != "output_tail"} for r in ser],
        "median_wall_s": statistics.median(r["wall_s"] for r in ser),
        "median_cpu_s": statistics.median(r["cpu_s"] for r in ser),
        "same_test_rmse": out["runs"][0]["test_rmse"] is not None
        and all(r["test_rmse"] == out["runs"][0]["test_rmse"] for r in ser + out["runs"]),
    }
    out["serial"]["wall_default_over_serial"] = out["median_wall_s"] / out["serial"]["median_wall_s"]
    return out


def measure_with_baseline(name, system_name, bench, extra, repeat, workdir: Path, base: Path, rev: str) -> dict:
    """The command on the baseline tree ``base`` and on this checkout, alternating (baseline first), ``repeat``
    times each; this checkout's result with a ``baseline`` entry: walls, CPU seconds, paired ratios, test RMSEs."""
    both: dict = {"baseline": [], "this": []}
    for k in range(repeat):
        both["baseline"].append(measure(name, system_name, bench, extra, 1, workdir, tag=f"_base{k}", tree=base))
        both["this"].append(measure(name, system_name, bench, extra, 1, workdir, tag=f"_this{k}"))
    out = _merged(both["this"])
    base_runs = [r["runs"][0] for r in both["baseline"]]
    wall_ratios = [a["wall_s"] / b["wall_s"] for a, b in zip(out["runs"], base_runs)]
    cpu_ratios = [a["cpu_s"] / b["cpu_s"] for a, b in zip(out["runs"], base_runs)]
    out["baseline"] = {
        "rev": rev,
        "runs": [{k: v for k, v in r.items() if k != "output_tail"} for r in base_runs],
        "median_wall_s": statistics.median(r["wall_s"] for r in base_runs),
        "median_cpu_s": statistics.median(r["cpu_s"] for r in base_runs),
        "test_rmse": [r["test_rmse"] for r in base_runs],
        "wall_ratios_this_over_baseline": wall_ratios,
        "cpu_ratios_this_over_baseline": cpu_ratios,
        "wall_ratio_median": statistics.median(wall_ratios),
        "cpu_ratio_median": statistics.median(cpu_ratios),
    }
    return out


def _compare(name, r) -> None:
    """The ratio of the CLI's test RMSE to the protocol's best setting (``real.json``)."""
    best = json.loads(BEST.read_text()).get(name, {}) if BEST.is_file() else {}
    ref, med = best.get("test_rmse"), r.get("test_rmse")
    r["best_setting_rmse"] = ref
    r["ratio_to_best"] = None if med is None or not ref else med / ref
    r["within_1_5x"] = None if med is None or not ref else bool(med <= 1.5 * ref)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--emps", type=Path, default=None, metavar="DIR")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--skip-tanks", action="store_true")
    p.add_argument("--results", type=Path, default=RESULTS)
    p.add_argument("--compare-only", action="store_true", help="only recompute the ratios to real.json")
    p.add_argument(
        "--jit", action="store_true", help="also each command with --jit, compiling (first run) and cached (second)"
    )
    p.add_argument("--starts", type=int, default=1, help="also each command with --starts K (K > 1), once")
    p.add_argument("--serial", action="store_true", help="also each command with --jobs 1, alternating")
    p.add_argument("--baseline", metavar="REV", help="also each command on that commit's tree, alternating")
    args = p.parse_args(argv)
    if args.baseline and args.serial:
        p.error("--baseline and --serial are measured in separate runs")

    def main_run(name, system_name, b, extra):
        if args.baseline:
            return measure_with_baseline(name, system_name, b, extra, args.repeat, work, base, args.baseline)
        if args.serial:
            return measure_with_serial(name, system_name, b, extra, args.repeat, work)
        return measure(name, system_name, b, extra, args.repeat, work)

    compile_tree(ROOT)  # the package's bytecode, as an installed package has it
    results = json.loads(args.results.read_text()) if args.results.is_file() else {}
    results["what"] = __doc__.split("\n\n")[1]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base = extract(args.baseline, work / "baseline") if args.baseline else Path()
        if not args.skip_tanks and not args.compare_only:
            b = cascaded_tanks()
            results["cascaded_tanks"] = main_run("cascaded_tanks", "tanks", b, [])
            if args.jit:
                results["cascaded_tanks"]["jit"] = measure_jit(
                    "cascaded_tanks", "tanks", b, [], work, results["cascaded_tanks"]
                )
            if args.starts > 1:
                results["cascaded_tanks"]["with_starts"] = measure(
                    "cascaded_tanks", "tanks", b, ["--starts", str(args.starts)], 1, work, tag="_starts"
                )
        if args.emps is not None and not args.compare_only:
            b = emps(args.emps)
            extra = ["--init-window", str(b.n_init)]
            results["emps"] = main_run("emps", "emps", b, extra)
            if args.jit:
                results["emps"]["jit"] = measure_jit("emps", "emps", b, extra, work, results["emps"])
            if args.starts > 1:
                results["emps"]["with_starts"] = measure(
                    "emps", "emps", b, [*extra, "--starts", str(args.starts)], 1, work, tag="_starts"
                )
    for name in ("cascaded_tanks", "emps"):
        if name in results:
            _compare(name, results[name])
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(results, indent=2) + "\n")
    for name in ("cascaded_tanks", "emps"):
        r = results.get(name)
        if r:
            print(
                f"{name}: exit {[x['exit'] for x in r['runs']]}, test RMSE {r['test_rmse']} {r['unit']} "
                f"(best setting {r['best_setting_rmse']}, ratio {r['ratio_to_best']}), "
                f"{r['median_wall_s']:.1f} s wall, {r['median_cpu_s']:.1f} s CPU (target {r['time_target_s']:g} s)"
            )
            br = r.get("baseline")
            if br:
                print(
                    f"  baseline {br['rev']}: {br['median_wall_s']:.1f} s wall, {br['median_cpu_s']:.1f} s CPU; "
                    f"this / baseline: wall {br['wall_ratio_median']:.3f}, CPU {br['cpu_ratio_median']:.3f} "
                    f"(medians of {len(br['runs'])} pairs); its test RMSE {br['test_rmse']}"
                )
            sr = r.get("serial")
            if sr:
                print(
                    f"  --jobs 1: {sr['median_wall_s']:.1f} s wall (default/serial {sr['wall_default_over_serial']:.2f}), "
                    f"the same test RMSE: {sr['same_test_rmse']}"
                )
            w = r.get("with_starts")
            if w:
                print(
                    f"  {w['command'].split('--starts ')[1].split()[0]} starts: exit {[x['exit'] for x in w['runs']]}, "
                    f"test RMSE {w['test_rmse']} {w['unit']}, {w['median_wall_s']:.1f} s wall"
                )
            j = r.get("jit")
            if j:
                print(
                    f"  --jit: {j['first_wall_s']:.1f} s compiling, {j['cached_wall_s']:.1f} s cached, exits "
                    f"{j['exits']}, the same test RMSE: {j['same_test_rmse_as_interpreted']}"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
