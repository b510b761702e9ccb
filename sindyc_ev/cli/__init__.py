"""Command-line interface: ``sindyc-ev COMMAND ...`` (one module per command).

Each command writes into a run folder (``--out DIR``) that appears only when
the command succeeds; an existing folder is replaced only with ``--force``.
The library never imports this package; heavy libraries are imported inside
the command that needs them, so ``sindyc-ev --help`` is fast. Every error
sindyc-ev raises on purpose (:class:`~sindyc_ev.errors.SindycEvError`) is
caught once, in :func:`main`, and printed as one line (exit 2).
"""

from __future__ import annotations

import argparse
import sys

from .. import __version__
from ..errors import SindycEvError

__all__ = ["main", "build_parser", "COMMANDS"]

#: The command modules, in the order ``--help`` lists them.
COMMANDS = ("simulate", "identify_data", "identify", "plan", "mpc", "compare", "track", "campaign", "run",
            "validate_epa", "config", "listing")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sindyc-ev``."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="sindyc-ev",
        description="SINDyC system identification and model predictive control, for any controlled system; "
                    "electric-vehicle energy management as the flagship application.")
    parser.add_argument("--version", action="version", version=f"sindyc-ev {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def _not_written(args) -> str:
    out = getattr(args, "out", None)
    if out is None:
        return ""
    return (f"; nothing was written to {out}" + (" (its previous content is intact)" if out.exists() else ""))


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SindycEvError as exc:
        from ..errors import OutputExistsError

        tail = "" if isinstance(exc, OutputExistsError) else _not_written(args)
        print(f"sindyc-ev {args.command}: error: {exc}{tail}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sindyc-ev {args.command}: interrupted; no output was written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
