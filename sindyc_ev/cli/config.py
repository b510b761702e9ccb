"""``sindyc-ev config``: print the default configuration of ``run``, or check a file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "run"]


def register(sub) -> None:
    c = sub.add_parser(
        "config",
        help="print the default configuration, or check one",
        description="Print the full, commented default configuration of `sindyc-ev run` "
        "(--default), or check a file and print it with every key resolved "
        "(--check FILE): every value, the initial state against every "
        "controller's bounds, the safety bounds on sizes ([limits]) and the cycle "
        "file.",
    )
    g = c.add_mutually_exclusive_group(required=True)
    g.add_argument("--default", action="store_true", help="print the default configuration")
    g.add_argument("--check", type=Path, metavar="FILE", help="validate FILE and print it resolved")
    c.add_argument("--no-comments", action="store_true", help="with --check: no comments")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.ev.config import default_config_toml, load_config

    if args.default:
        sys.stdout.write(default_config_toml())
        return 0
    cfg = load_config(args.check)
    _check_cycle(cfg)
    sys.stdout.write(cfg.to_toml(comments=not args.no_comments))
    print(f"# {args.check}: valid", file=sys.stderr)
    return 0


def _check_cycle(cfg) -> None:
    """``[study] cycle`` loads (:func:`sindyc_ev.ev.cycles.load_cycle`: every check of a cycle file) and
    the stretch driven is long enough for a plan (:data:`sindyc_ev.ev.cycles.MIN_PLAN_DURATION_S`)."""
    from sindyc_ev.errors import ConfigError, CycleError
    from sindyc_ev.ev.cycles import MIN_PLAN_DURATION_S, load_cycle

    try:
        cycle = load_cycle(cfg.study.cycle)
    except CycleError as exc:
        raise ConfigError(f"[study] cycle: {exc}") from None
    if cycle.duration_s < MIN_PLAN_DURATION_S:
        raise ConfigError(
            f"[study] cycle: {cycle.name} lasts {cycle.duration_s:g} s, too short for a plan (at "
            f"least {MIN_PLAN_DURATION_S:g} s)"
        )
