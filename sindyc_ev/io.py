"""Safe file output: atomic writes and run folders that are never half-written."""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sindyc_ev.errors import OutputExistsError

__all__ = [
    "atomic_write_text",
    "write_json",
    "strict_json_data",
    "check_output",
    "run_folder",
    "OutputExistsError",
    "MANIFEST",
]


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def strict_json_data(data):
    """``data`` with every NaN/inf replaced by ``None`` (JSON ``null``), and the dotted paths replaced.

    Returns ``(clean, paths)``. numpy scalars and arrays become Python numbers and lists.
    """
    bad: list[str] = []

    def walk(obj, where):
        if isinstance(obj, dict):
            return {k: walk(v, f"{where}{k}.") for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [walk(v, f"{where}{i}.") for i, v in enumerate(obj)]
        if isinstance(obj, np.ndarray):
            return walk(obj.tolist(), where)
        if isinstance(obj, np.generic):
            obj = obj.item()
        if isinstance(obj, float) and not np.isfinite(obj):
            bad.append(where.rstrip("."))
            return None
        return obj

    return walk(data, ""), bad


def write_json(path: str | Path, data) -> Path:
    """Write ``data`` as strict, indented JSON (numpy scalars and arrays allowed), atomically.

    JSON has no NaN or infinity: each becomes ``null``, and a top-level dict gets
    ``"nonfinite_values": {"fields": [...], "reason": ...}`` naming them, so that a reader
    sees that a number is missing and why, instead of a file other programs cannot parse.
    """
    clean, bad = strict_json_data(data)
    if bad and isinstance(clean, dict):
        clean["nonfinite_values"] = {
            "fields": bad[:50],
            "count": len(bad),
            "reason": "NaN or infinite in the computation; written as null",
        }
    return atomic_write_text(path, json.dumps(clean, indent=2, default=_jsonable, allow_nan=False) + "\n")


#: The manifest every run folder carries: ``--force`` replaces only a folder that has it.
MANIFEST = ".sindyc-ev-run.json"
#: Longest folder name accepted for ``--out`` (a file system allows 255 bytes; the temporary
#: sibling adds a prefix and a suffix).
MAX_NAME_BYTES = 200
_HELD_LOCKS: dict[Path, Path] = {}
#: Folders above an output folder that its command created (removed again if they stay empty).
_CREATED_PARENTS: dict[Path, list[Path]] = {}
#: The temporary ``.NAME.PID.XXXX.partial`` folders of the run folders being written.
_ACTIVE_PARTIALS: set[Path] = set()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    return True


def _is_sindyc_ev(pid: int) -> bool:
    """``pid`` runs sindyc-ev (its command line names ``sindyc-ev`` or ``sindyc_ev``), as far as
    ``/proc`` tells; where it does not tell, a live pid counts as one."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            cmdline = fh.read().replace(b"\0", b" ")
    except FileNotFoundError:
        return not os.path.isdir("/proc")  # no /proc: cannot tell; gone: not
    except OSError:
        return True
    return b"sindyc-ev" in cmdline or b"sindyc_ev" in cmdline


def _holds_lock(pid: int) -> bool:
    """A lock's ``pid`` still holds it: alive and a sindyc-ev process (a reused pid does not)."""
    return _pid_alive(pid) and _is_sindyc_ev(pid)


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_target(out: Path, force: bool) -> None:
    """The checks of :func:`check_output` that need no lock."""
    if out.name == "..":
        raise OutputExistsError(
            f"--out {out} names no folder of its own (it ends in '..'); give the "
            f"folder itself, e.g. --out {Path(os.path.normpath(out)) / 'run'}"
        )
    resolved = out.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise OutputExistsError(
            f"--out {out} is the current directory or one of its parents; give a new folder, e.g. --out runs/study"
        )
    if len(out.name.encode()) > MAX_NAME_BYTES or len(str(resolved).encode()) > 3800:
        raise OutputExistsError(
            f"--out {str(out)[:60]}... is too long a path (a folder name of at most "
            f"{MAX_NAME_BYTES} bytes, a path under 3800); choose a shorter one"
        )
    anchor = _nearest_existing(resolved.parent)
    if not anchor.is_dir():
        raise OutputExistsError(f"--out {out}: {anchor} is a file, not a folder; choose another --out")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise OutputExistsError(
            f"--out {out}: cannot create anything in {anchor} (no write permission); choose another --out"
        )
    if out.exists() or out.is_symlink():
        if not force:
            raise OutputExistsError(
                f"output folder {out} exists already; choose another --out or pass --force to replace it"
            )
        if not out.is_dir() or out.is_symlink():
            raise OutputExistsError(
                f"--out {out} is {'a symbolic link' if out.is_symlink() else 'a file'}; "
                "--force replaces only a previous sindyc-ev output folder, never a file"
            )
        if not (out / MANIFEST).is_file() and any(out.iterdir()):
            raise OutputExistsError(
                f"--out {out} is not a sindyc-ev output folder (no {MANIFEST} in it); "
                "--force replaces only those; remove it yourself or choose another --out"
            )


def _lock_path(out: Path) -> Path:
    return out.parent / f".{out.name}.lock"


def _acquire(out: Path) -> None:
    """Take ``out``'s lock file (one sindyc-ev process per output folder); a dead holder's is taken over."""
    key = out.resolve()
    if key in _HELD_LOCKS:
        return
    lock = _lock_path(key)
    missing = [p for p in [lock.parent, *lock.parent.parents] if not p.exists()]
    lock.parent.mkdir(parents=True, exist_ok=True)
    _CREATED_PARENTS[key] = missing  # deepest first: removed again if the command writes nothing
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and _holds_lock(pid):
                raise OutputExistsError(
                    f"another sindyc-ev process (pid {pid}) is writing {out}; wait for it "
                    f"or choose another --out; if no sindyc-ev runs there (ps -p {pid}), "
                    f"remove its lock file: rm {lock}"
                ) from None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(lock)  # left by a process that died, or whose pid now runs something else
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(f"{os.getpid()}\n")
        _HELD_LOCKS[key] = lock
        _clean_stale_partials(key)
        return
    raise OutputExistsError(f"could not take the lock {lock} of {out}; choose another --out")


def _release(out: Path) -> None:
    key = out.resolve()
    lock = _HELD_LOCKS.pop(key, None)
    if lock is not None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)
    for folder in _CREATED_PARENTS.pop(key, []):  # the parents this command created, if still empty
        try:
            folder.rmdir()
        except OSError:
            break  # not empty (the output is in it, or something else is): keep it and its parents


@atexit.register
def release_locks() -> None:
    """Release every output-folder lock this process holds (at exit, and when a command returns)."""
    for key in list(_HELD_LOCKS):
        _release(key)


def _clean_stale_partials(out: Path) -> list[Path]:
    """Remove the temporary folders ``.NAME.PID.*.partial`` of processes that no longer run."""
    removed = []
    for p in out.parent.glob(f".{out.name}.*.partial"):
        parts = p.name[len(out.name) + 2 :].split(".")
        if parts and parts[0].isdigit() and not _holds_lock(int(parts[0])):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def check_output(out_dir: str | Path, force: bool = False) -> Path:
    """Fail before any work when ``out_dir`` cannot become this run's output; lock it.

    Refused: an existing ``out_dir`` without ``force``; with ``force``, anything but a previous
    sindyc-ev output folder (it holds :data:`MANIFEST`) or an empty folder — never a file, a
    link, the current directory or one of its parents; a path under a file, in a folder without
    write permission, or too long; a folder another sindyc-ev process is writing (its lock file
    ``.NAME.lock`` beside it). The lock is held until :func:`run_folder` ends (or the process
    exits), so that two concurrent runs never replace each other's output; temporary folders
    left by processes that died are removed.
    """
    out = Path(out_dir)
    _check_target(out, force)
    _acquire(out)
    return out


#: The signal (SIGTERM or SIGINT) this process received, as recorded by the command line's handler.
#: An exception raised by a signal handler can be swallowed (when the signal lands inside a callback
#: from C, e.g. a solver's or the import system's), so a run folder is never committed once a
#: signal arrived, whatever happened to the exception.
_signal_state: dict = {"signum": None}


def note_signal(signum: int) -> None:
    """Record that the process received ``signum`` (called by the signal handler)."""
    _signal_state["signum"] = int(signum)


def signal_received() -> int | None:
    """The signal recorded by :func:`note_signal`, or None."""
    return _signal_state["signum"]


def check_not_interrupted() -> None:
    """Raise :class:`KeyboardInterrupt` if a signal was recorded (its exception may have been lost)."""
    if _signal_state["signum"] is not None:
        raise KeyboardInterrupt(f"signal {_signal_state['signum']} received")


def _descendants(pid: int) -> list[int]:
    """The live descendants of ``pid`` (from /proc; empty where there is none)."""
    children: dict[int, list[int]] = {}
    try:
        entries = [int(e) for e in os.listdir("/proc") if e.isdigit()]
    except OSError:
        return []
    for child in entries:
        try:
            with open(f"/proc/{child}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(child)
    found, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        found.extend(kids)
        todo.extend(kids)
    return found


def emergency_cleanup() -> None:
    """What an interrupted command leaves, removed at once (before ``os._exit``, when a signal
    must end the process without waiting for the code it interrupted): the temporary run folders
    being written, the locks and the parent folders created, every child process (killed)."""
    import signal as _signal

    for pid in _descendants(os.getpid()):
        with contextlib.suppress(OSError):
            os.kill(pid, _signal.SIGKILL)
    for tmp in list(_ACTIVE_PARTIALS):
        shutil.rmtree(tmp, ignore_errors=True)
    _ACTIVE_PARTIALS.clear()
    release_locks()


@contextlib.contextmanager
def run_folder(out_dir: str | Path, *, force: bool = False, command: str | None = None) -> Iterator[Path]:
    """Yield a temporary folder that becomes ``out_dir`` only if the block succeeds.

    The folder (``.NAME.PID.XXXX.partial``) is built beside ``out_dir`` and renamed into place
    at the end, so an interrupted or failed command leaves no partial output and never damages
    an earlier run. It gets :data:`MANIFEST` (what wrote it, when), which is what lets a later
    ``--force`` replace it. The checks and the lock of :func:`check_output` apply; an
    ``out_dir`` that appeared meanwhile without ``force`` is not replaced: the finished output
    is kept as ``NAME.new-PID`` and :class:`OutputExistsError` says so.
    """
    out = check_output(out_dir, force)
    tmp = None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.{os.getpid()}.", suffix=".partial"))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp creates 0700; give the usual folder mode
        _ACTIVE_PARTIALS.add(tmp)
        try:
            yield tmp
            check_not_interrupted()
            _write_manifest(tmp, command)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _commit(tmp, out, force)
    finally:
        _ACTIVE_PARTIALS.discard(tmp)
        _release(out)


def _write_manifest(folder: Path, command: str | None) -> None:
    import datetime as _dt
    import sys

    from sindyc_ev import __version__

    info = {
        "tool": "sindyc-ev",
        "version": __version__,
        "pid": os.getpid(),
        "command": command if command is not None else " ".join(["sindyc-ev"] + sys.argv[1:]),
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
    }
    atomic_write_text(folder / MANIFEST, json.dumps(info, indent=2) + "\n")


def _commit(tmp: Path, out: Path, force: bool) -> None:
    """Move the finished ``tmp`` into ``out`` (replacing a previous run only with ``force``)."""
    if out.exists() and not force:
        keep = out.with_name(f"{out.name}.new-{os.getpid()}")
        os.replace(tmp, keep)
        raise OutputExistsError(
            f"{out} appeared while this run worked and --force was not given: it was "
            f"not replaced; this run's output is in {keep}"
        )
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    moved = False
    try:
        if out.exists():
            _check_target(out, True)  # still a sindyc-ev folder
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
            moved = True
        os.replace(tmp, out)
    except OSError as exc:
        if moved and not out.exists():
            os.replace(old, out)  # put the previous run back
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputExistsError(
            f"could not move the finished output into {out}: {exc}; the previous content, if any, is unchanged"
        ) from exc
    if moved:
        shutil.rmtree(old, ignore_errors=True)
