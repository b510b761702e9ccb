"""Cascaded Tanks: the upper tank's overflow (spill) gate and the physical support, chosen on validation.

Each candidate is swept over thresholds by
:func:`~sindyc_ev.identification.simulation_error.identify_simulation` on the training record Est with its
last 20 % held out (the protocol of ``bench_real.py``); only the validation block's free-run NRMSE is
recorded — the test record is not read. Candidates, ``KIND:LEVEL:WIDTH``:

* ``spill``: ``linear+features`` (Torricelli sqrt features) plus the spill gate
  u·0.5·(1 + tanh((h1 − LEVEL)/WIDTH)), every term allowed;
* ``spill2``: the same plus the lower tank's own gate 0.5·(1 + tanh((h2 − LEVEL)/WIDTH));
* ``phys``: the physical support dh1 = a·u − b·sqrt(h1) − c·spill, dh2 = e·sqrt(h1) − f·sqrt(h2) + g·spill;
* ``physc``: ``phys`` with a constant in dh2 (the sensor's offset) — the shipped ``TANK_SUPPORT``;
* ``physn``: ``physc`` without the spill (Torricelli only).

Usage::

    python benchmarks/tanks_overflow_grid.py [CANDIDATE ...]

Appends each candidate's sweep to ``benchmarks/results/tanks_overflow_grid.json``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_real as br  # noqa: E402

from sindyc_ev import System  # noqa: E402
from sindyc_ev.data import cascaded_tanks  # noqa: E402
from sindyc_ev.data import systems as ds_  # noqa: E402
from sindyc_ev.identification.features import ExpressionFeature  # noqa: E402
from sindyc_ev.system import FitHints  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "tanks_overflow_grid.json"
DEFAULT = [
    "spill:9.5:0.25",
    "spill:9:0.5",
    "spill:8:0.5",
    "spill2:9:0.5",
    "phys:9.5:0.25",
    "physc:9.5:0.25",
    "physc:9.5:0.1",
    "physc:9.25:0.25",
    "physc:9.75:0.25",
    "physc:9:0.5",
    "physc:8:0.5",
    "physn",
]


def _gate(h: str, level: str, width: str) -> str:
    return f"0.5*(1 + tanh(({h} - {level})/{width}))"


def _system(features, tag: str) -> System:
    hints = FitHints(product_features=tuple(ds_.TANK_FEATURES) + tuple(features))
    return br.tanks_variant(dict(ds_.tanks.enforced_bounds), hints, tag)


def candidate(label: str):
    """``(system, support)`` of a candidate label (module docstring)."""
    kind, *p = label.split(":")
    if kind == "physn":
        return _system([], label), {"h1_v": ["u_v", "sqrt(h1_v)"], "h2_v": ["1", "sqrt(h1_v)", "sqrt(h2_v)"]}
    level, width = p
    feats = [ExpressionFeature(f"u_v*{_gate('h1_v', level, width)}", name="spill")]
    if kind == "spill2":
        feats.append(ExpressionFeature(_gate("h2_v", level, width), name="over2"))
    support = None
    if kind == "phys":
        support = {"h1_v": ["u_v", "sqrt(h1_v)", "spill"], "h2_v": ["sqrt(h1_v)", "sqrt(h2_v)", "spill"]}
    elif kind == "physc":
        support = {"h1_v": ["u_v", "sqrt(h1_v)", "spill"], "h2_v": ["1", "sqrt(h1_v)", "sqrt(h2_v)", "spill"]}
    return _system(feats, label), support


def run(label: str) -> dict:
    system, support = candidate(label)
    out = br.validation_candidate(
        label, system, cascaded_tanks().train, 0, cascaded_tanks().n_init, "val_rmse_v", support=support
    )
    return {"label": label, "support": support, **{k: v for k, v in out.items() if k != "label"}}


def main(argv=None) -> int:
    br.write_validation_grid(RESULTS, list(argv if argv is not None else sys.argv[1:]) or DEFAULT, run)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
