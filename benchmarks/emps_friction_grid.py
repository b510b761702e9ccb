"""EMPS: the axis's friction terms and the Stribeck velocity, chosen on validation.

Each candidate is swept over thresholds by
:func:`~sindyc_ev.identification.simulation_error.identify_simulation` on the training record DATA_EMPS with
its last 20 % held out (the protocol of ``bench_real.py``); only the validation block's free-run NRMSE is
recorded — the test record (DATA_EMPS_PULSES) is not read. Candidates:

* ``janot``: Janot et al. 2019's model, dv/dt = a + b·vir − c·v − d·sign(v);
* ``abs``: with the direction-dependent viscous friction e·|v|;
* ``stribeck:VS``: ``janot`` with the Stribeck term f·sign(v)·exp(−(v/VS)²), VS in m/s;
* ``abs+stribeck:VS``: both (the shipped ``EMPS_SUPPORT`` at VS = ``EMPS_STRIBECK_MPS``).

Usage::

    python benchmarks/emps_friction_grid.py --emps DIR [--starts N] [CANDIDATE ...]

Writes each candidate's sweep to ``benchmarks/results/emps_friction_grid.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_real as br  # noqa: E402

from sindyc_ev.data import emps  # noqa: E402
from sindyc_ev.data import systems as ds_  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "emps_friction_grid.json"
DEFAULT = [
    "janot",
    "abs",
    "stribeck:0.01",
    "abs+stribeck:0.005",
    "abs+stribeck:0.01",
    "abs+stribeck:0.02",
    "abs+stribeck:0.03",
    "abs+stribeck:0.05",
]


def candidate(label: str):
    """The EMPS system of a candidate label (module docstring)."""
    kind, _, vs = label.partition(":")
    terms = list(ds_.EMPS_SUPPORT_JANOT["v_mps"])
    sign, absv = ds_.EMPS_FEATURES[0], ds_.EMPS_FEATURES[1]
    features = [sign, absv]
    if "abs" in kind.split("+"):
        terms.append("abs(v_mps)")
    if "stribeck" in kind.split("+"):
        features.append(ds_.emps_stribeck(float(vs)))
        terms.append("stribeck(v_mps)")
    return br._emps_system({"v_mps": tuple(terms)}, features=tuple(features))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--emps", type=Path, required=True, metavar="DIR", help="the folder of DATA_EMPS.mat")
    p.add_argument("--starts", type=int, default=1, help="starts of each sweep (default %(default)s)")
    p.add_argument("candidates", nargs="*", help=f"candidate labels (default: {' '.join(DEFAULT)})")
    args = p.parse_args(argv)
    bench = emps(args.emps)
    br.write_validation_grid(
        RESULTS,
        args.candidates or DEFAULT,
        lambda label: br.validation_candidate(
            label, candidate(label), bench.train, 1, bench.n_init, "val_rmse_m", starts=args.starts
        ),
        "validation block only (the last 20 % of DATA_EMPS); the test record is not read",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
