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
import errno
import sys

from sindyc_ev import __version__
from sindyc_ev.errors import SindycEvError

__all__ = ["main", "build_parser", "COMMANDS"]

#: The command modules, in the order ``--help`` lists them.
COMMANDS = (
    "simulate",
    "identify_data",
    "identify",
    "evaluate",
    "plan",
    "mpc",
    "compare",
    "track",
    "campaign",
    "run",
    "validate_epa",
    "config",
    "listing",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sindyc-ev``."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="sindyc-ev",
        description="SINDyC system identification and model predictive control, for any controlled system; "
        "electric-vehicle energy management as the flagship application.",
    )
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
    return f"; nothing was written to {out}" + (" (its previous content is intact)" if out.exists() else "")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that every ``finally`` and context manager
    runs: the temporary run folder is removed, the lock released, worker processes stopped."""


#: Seconds a signalled command has to end by itself (its ``finally`` blocks, its workers' shutdown)
#: before it is ended at once: the whole process ends within 2 s of a SIGTERM or Ctrl-C, even when
#: the signal's exception is swallowed inside a solver's callback or a worker pool's shutdown hangs.
SIGNAL_GRACE_S = 1.5
#: ``process``: this ``main`` is the process's own (``python -m sindyc_ev``, the ``sindyc-ev``
#: script; never a library caller's or a test's): only then may a signal end the process at once.
_state = {"process": False, "command": "", "reported": False}


def _signal_code(signum) -> int:
    import signal

    return 143 if signum == signal.SIGTERM else 130


def _interrupted_line(command: str, code: int) -> str:
    what = "terminated (SIGTERM)" if code == 143 else "interrupted"
    return f"sindyc-ev {command}: {what}; no output was written\n"


def _exit_now(signum, frame=None):  # pragma: no cover - exercised by tests/cli/test_sigterm.py in a subprocess
    """End the process at once with 143 (SIGTERM) or 130: remove the partial run folders and the
    locks, kill the child processes, say so on stderr (unless said already)."""
    import os

    from sindyc_ev.io import emergency_cleanup

    try:
        emergency_cleanup()
    finally:
        code = _signal_code(signum)
        if not _state["reported"]:
            os.write(2, _interrupted_line(_state["command"], code).encode())
        os._exit(code)


def _watchdog(signum) -> None:  # pragma: no cover - a subprocess's
    import time

    time.sleep(SIGNAL_GRACE_S)
    _exit_now(signum)


def _on_signal(signum, frame):  # pragma: no cover - exercised by tests/cli/test_sigterm.py in a subprocess
    import signal
    import threading

    from sindyc_ev.io import note_signal, signal_received

    first = signal_received() is None
    note_signal(signum)  # kept even if the exception below is swallowed: the output is then not committed
    if _state["process"]:
        if not first:
            _exit_now(signum)  # a second signal ends the process at once, with the same codes
        threading.Thread(target=_watchdog, args=(signum,), daemon=True, name="sindyc-ev-signal").start()
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _interrupted_code(command: str) -> int:
    """143 after SIGTERM, 130 after Ctrl-C (the signal the handler recorded), said on stderr."""
    from sindyc_ev.io import signal_received

    _state["reported"] = True
    code = _signal_code(signal_received())
    sys.stderr.write(_interrupted_line(command, code))
    return code


#: Errors of the file system that are the user's to fix (exit 2), not bugs: a full disk or quota, a
#: read-only file system, missing permissions.
_USER_SIDE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)


def _internal_error(args, exc: BaseException) -> int:
    """An internal error (a bug): one line, the traceback saved to a file it names; exit 3."""
    where = _save_traceback(args.command)
    print(
        f"sindyc-ev {args.command}: internal error: {type(exc).__name__}: {str(exc)[:300]}"
        f"{_not_written(args)}. This is a bug; the full traceback is in {where or '(could not be saved)'}; "
        "please report it with that file",
        file=sys.stderr,
    )
    return 3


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


class _QuietAfterSignal:
    """``sys.stderr`` that, once a signal was received, passes only the command's own lines.

    A signal interrupts whatever runs: CasADi reports it by writing its exception's name
    (``KeyboardInterrupt``) when it lands inside IPOPT/FATROP, a Dask client's event loop logs its
    interrupted gathers with tracebacks while it closes. The command says itself what happened, in
    one line (``sindyc-ev COMMAND: terminated ...``); the rest would be stray lines and tracebacks of
    an interruption that is not an error. Before a signal everything passes through unchanged.
    """

    def __init__(self, stream):
        self._stream = stream
        self._ours = False  # inside a line the command itself writes

    def write(self, text):
        from sindyc_ev.io import signal_received

        if signal_received() is None:
            return self._stream.write(text)
        if text.startswith("sindyc-ev ") or self._ours:
            self._ours = not text.endswith("\n")
            return self._stream.write(text)
        return len(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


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
    _state.update(process=argv is None, command=args.command, reported=False)
    if _state["process"] and not isinstance(sys.stderr, _QuietAfterSignal):
        sys.stderr = _QuietAfterSignal(sys.stderr)
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    else:  # pragma: no cover - signals can only be handled in the main thread
        previous = {}
    try:
        from sindyc_ev.cli._common import check_inputs_outside_output

        check_inputs_outside_output(args)  # inputs are never inside what --force may replace
        code = int(args.func(args) or 0)
        from sindyc_ev.io import signal_received

        # a signal whose exception was swallowed along the way: the run folder was not committed
        return _interrupted_code(args.command) if signal_received() is not None else code
    except SindycEvError as exc:
        from sindyc_ev.errors import OutputExistsError

        tail = "" if isinstance(exc, OutputExistsError) else _not_written(args)
        print(f"sindyc-ev {args.command}: error: {exc}{tail}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Terminated (SIGTERM) included: the handler recorded which signal it was
        return _interrupted_code(args.command)
    except OSError as exc:
        if exc.errno not in _USER_SIDE_ERRNOS:
            return _internal_error(args, exc)
        what = {
            errno.ENOSPC: "the disk is full",
            errno.EDQUOT: "the disk quota is exceeded",
            errno.EROFS: "the file system is read-only",
        }.get(exc.errno, "permission denied")
        where = f" ({exc.filename})" if exc.filename else ""
        print(
            f"sindyc-ev {args.command}: error: cannot write{where}: {what}; free space or choose another "
            f"--out{_not_written(args)}",
            file=sys.stderr,
        )
        return 2
    except (MemoryError, RecursionError) as exc:
        print(
            f"sindyc-ev {args.command}: error: the input is too large or too deeply nested for this run "
            f"({type(exc).__name__}); reduce it{_not_written(args)}",
            file=sys.stderr,
        )
        return 2
    except Exception as exc:  # noqa: BLE001 - an internal error: one line, the traceback in a file
        return _internal_error(args, exc)
    finally:
        from sindyc_ev.io import release_locks, signal_received

        release_locks()  # an output folder checked at the start but never written is free again
        for s, handler in previous.items():
            # the process's own main: a signal while the interpreter shuts down (workers, atexit)
            # ends it at once with 143/130, never with the default -15/-2
            signal.signal(s, _exit_now if _state["process"] else handler)
        if _state["process"] and signal_received() is not None:  # pragma: no cover - a subprocess's
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            _exit_now(signal_received())  # no interpreter shutdown to wait for (workers, threads)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
