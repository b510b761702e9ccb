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

from sindyc_ev import __version__
from sindyc_ev.errors import SindycEvError

__all__ = ["main", "build_parser", "COMMANDS"]

#: The command modules, in the order ``--help`` lists them.
COMMANDS = ("simulate", "identify_data", "identify", "evaluate", "plan", "mpc", "compare", "track", "campaign", "run",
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


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that every ``finally`` and context manager
    runs: the temporary run folder is removed, the lock released, worker processes stopped."""


def _on_signal(signum, frame):  # pragma: no cover - exercised by tests/test_signals.py in a subprocess
    import signal

    from sindyc_ev.io import note_signal

    note_signal(signum)  # kept even if the exception below is swallowed: the output is then not committed
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _interrupted_code(command: str) -> int:
    import signal

    from sindyc_ev.io import signal_received

    if signal_received() == signal.SIGTERM:
        print(f"sindyc-ev {command}: terminated (SIGTERM); no output was written", file=sys.stderr)
        return 143
    print(f"sindyc-ev {command}: interrupted; no output was written", file=sys.stderr)
    return 130


def _save_traceback(command: str) -> str | None:
    """Write the current exception's traceback to a temporary file; its path (None if that failed)."""
    import tempfile
    import traceback

    try:
        fd, path = tempfile.mkstemp(prefix=f"sindyc-ev-{command}-", suffix=".traceback.txt")
        with open(fd, "w", encoding="utf-8") as fh:
            fh.write(f"sindyc-ev {__version__}, command: {' '.join(sys.argv)}\n\n")
            traceback.print_exc(file=fh)
        return path
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code.

    Exit codes: 0 success; 1 a result that failed its own criteria (a failed closed loop, an
    identification above its error limit); 2 a problem with the input (a message names it and
    nothing is written); 3 an internal error (one line, the traceback saved to a file); 130
    interrupted (Ctrl-C), 143 terminated (SIGTERM) — no output written in either case.
    """
    import signal
    import threading

    parser = build_parser()
    args = parser.parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    else:  # pragma: no cover - signals can only be handled in the main thread
        previous = {}
    try:
        code = int(args.func(args) or 0)
        from sindyc_ev.io import signal_received

        # a signal whose exception was swallowed along the way: the run folder was not committed
        return _interrupted_code(args.command) if signal_received() is not None else code
    except SindycEvError as exc:
        from sindyc_ev.errors import OutputExistsError

        tail = "" if isinstance(exc, OutputExistsError) else _not_written(args)
        print(f"sindyc-ev {args.command}: error: {exc}{tail}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"sindyc-ev {args.command}: terminated (SIGTERM); no output was written", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        return _interrupted_code(args.command)
    except (MemoryError, RecursionError) as exc:
        print(f"sindyc-ev {args.command}: error: the input is too large or too deeply nested for this run "
              f"({type(exc).__name__}); reduce it{_not_written(args)}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - an internal error: one line, the traceback in a file
        where = _save_traceback(args.command)
        print(f"sindyc-ev {args.command}: internal error: {type(exc).__name__}: {str(exc)[:300]}"
              f"{_not_written(args)}. This is a bug; the full traceback is in {where or '(could not be saved)'}; "
              "please report it with that file", file=sys.stderr)
        return 3
    finally:
        from sindyc_ev.io import release_locks

        release_locks()  # an output folder checked at the start but never written is free again
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
