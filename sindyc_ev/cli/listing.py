"""``sindyc-ev list``: what is registered (systems, libraries, controllers, estimators, signals)."""

from __future__ import annotations

import argparse

__all__ = ["register", "run", "registries"]


def registries() -> dict:
    """Kind → registry (every one sindyc-ev has)."""
    from sindyc_ev.control.registry import CONTROLLERS
    from sindyc_ev.estimation.registry import ESTIMATORS
    from sindyc_ev.identification.libraries import LIBRARIES
    from sindyc_ev.signals import SIGNALS
    from sindyc_ev.systems import SYSTEMS

    return {
        "systems": SYSTEMS,
        "libraries": LIBRARIES,
        "controllers": CONTROLLERS,
        "estimators": ESTIMATORS,
        "signals": SIGNALS,
    }


def register(sub) -> None:
    p = sub.add_parser(
        "list",
        help="list the registered systems, libraries, controllers, estimators and signals",
        description="Print what sindyc-ev has registered: systems (--model), identification "
        "libraries (--library), controllers (--controller), state estimators "
        "(--estimator), excitation signals "
        "(--signal), and the EPA-tested vehicles (--vehicle).",
    )
    p.add_argument(
        "kind",
        nargs="?",
        choices=("systems", "libraries", "controllers", "estimators", "signals", "vehicles"),
        default=None,
        help="what to list (vehicles: the EPA-tested cars of --vehicle; not listed by default)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.kind == "vehicles":
        from sindyc_ev.ev.epa import epa_tests_of, epa_vehicles

        print("vehicles (EPA 2022 test-car list; --vehicle NAME):")
        for name in epa_vehicles():
            t = epa_tests_of(name)[0]
            print(f"  {name:58s} {t.test_weight_kg:6.0f} kg, {t.drive}")
        return 0
    for kind, reg in registries().items():
        if args.kind not in (None, kind):
            continue
        print(f"{kind}:")
        for e in reg.entries():
            extra = ""
            if kind == "controllers":
                extra = f" [prediction: {e.prediction}]"
            elif e.tags:
                extra = f" [{', '.join(sorted(e.tags))}]"
            print(f"  {e.name:16s} {e.description}{extra}")
    return 0
