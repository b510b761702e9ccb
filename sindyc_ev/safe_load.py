"""Reading the files a user names, safely: one place for every check before the content is parsed.

Every loader of a user file — drive cycles, surrogate JSON, ``dataset.json`` and its
trajectory CSVs, CSV logs, tracking references, TOML configurations and parameter files —
reads it through this module, so that every problem becomes one
:class:`~sindyc_ev.errors.SindycEvError` that names the file and says what to do, never a
traceback and never minutes of work on an absurd input:

* the path does not exist, is a folder, cannot be read (permissions) →
  :class:`~sindyc_ev.errors.MissingFileError` (missing, folder) or
  :class:`~sindyc_ev.errors.DataError` (unreadable);
* the file is larger than the limit of its kind, holds more rows than the limit, is not
  UTF-8 text, has a CSV field longer than :data:`MAX_CSV_FIELD_CHARS` or JSON nested deeper
  than :data:`MAX_JSON_DEPTH` → :class:`~sindyc_ev.errors.DataError`.

A caller with its own error class (``CycleError`` for cycles, ``ConfigError`` for TOML, the
surrogate's ``IdentificationError``) passes it as ``error=``; every problem then raises
that class. Messages quote at most :data:`SNIPPET_CHARS` characters of a file's content
(:func:`snippet`): a file that is not what it claims is not echoed.

The limits (``MAX_*``) are module constants, each documented with its reason: far above any
real input, far below what exhausts memory or time.

Examples
--------
>>> import json, os, tempfile
>>> from sindyc_ev.safe_load import read_json
>>> folder = tempfile.mkdtemp()
>>> path = os.path.join(folder, "deep.json")
>>> with open(path, "w") as fh:
...     _ = fh.write("[" * 100 + "]" * 100)
>>> read_json(path, "surrogate file")
Traceback (most recent call last):
...
sindyc_ev.errors.DataError: .../deep.json: JSON nested deeper than 64 levels; sindyc-ev's files nest at most a few levels — this is not a file sindyc-ev wrote
>>> read_json(folder, "surrogate file")
Traceback (most recent call last):
...
sindyc_ev.errors.MissingFileError: ... is a folder, not a surrogate file; give the path of the file itself
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from sindyc_ev.errors import DataError, MissingFileError

__all__ = [
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_TOML_BYTES",
    "MAX_CSV_BYTES",
    "MAX_CSV_ROWS",
    "MAX_CYCLE_ROWS",
    "MAX_CSV_FIELD_CHARS",
    "SNIPPET_CHARS",
    "snippet",
    "check_file",
    "read_text",
    "read_json",
    "read_csv_rows",
    "MAX_INTEGER",
    "check_integers",
]

#: Largest JSON input (surrogate, ``dataset.json``): 50 MB. The files sindyc-ev writes are tens of
#: KB (a thermal model's physics surrogate: 14 KB); ``json.loads`` needs several times the file's
#: size in memory, so 50 MB bounds a load to a few hundred MB (a 120 MB file was accepted).
MAX_JSON_BYTES = 50 * 1024 * 1024
#: Deepest JSON nesting: 64 levels. sindyc-ev's own files nest at most 5 (``library.powers`` is a
#: list of lists inside an object); Python's decoder recurses per level and fails with a
#: ``RecursionError`` near 1000 (a file nested 100 000 deep did).
MAX_JSON_DEPTH = 64
#: Largest TOML input (``--config``, ``--params``): 1 MB; the full commented default is about 15 KB.
MAX_TOML_BYTES = 1024 * 1024
#: Largest CSV input (logs, dataset trajectories, references, cycles): 200 MB, i.e. a million rows
#: of a dozen numbers, which is what :data:`MAX_CSV_ROWS` admits.
MAX_CSV_BYTES = 200 * 1024 * 1024
#: Most data rows of a CSV log, trajectory or reference: 1 000 000 (11.6 days at 1 Hz, 28 h at
#: 10 Hz). Read as text first, a million rows of six columns take about 0.5 GB (measured).
MAX_CSV_ROWS = 1_000_000
#: Most samples of a drive cycle: 200 000 = 55 h at 1 Hz (the longest regulatory cycle is 1874 s).
#: The planner's problem grows with the samples: a 10⁶-row cycle ran 137 s and used 6 GB before it
#: failed.
MAX_CYCLE_ROWS = 200_000
#: Longest CSV field: Python's default ``csv.field_size_limit()``, 131 072 characters (a number
#: never needs more than about 30). The limit is not raised: such a field means a wrong file.
MAX_CSV_FIELD_CHARS = 131_072
#: Largest integer (in magnitude) a JSON or TOML file may hold: 2⁶³ − 1, TOML's own range. Every
#: number sindyc-ev reads fits; a larger one overflowed ``float()`` deep inside a command (a bug
#: report instead of the file's problem), and one of over 4300 digits is refused by Python itself.
MAX_INTEGER = 2**63 - 1
#: Characters of a file's content a message may quote.
SNIPPET_CHARS = 40
_MB = 1024 * 1024


def snippet(value, limit: int = SNIPPET_CHARS) -> str:
    """How a message quotes a value read from a file: its ``repr``, cut after ``limit`` characters
    (saying how long it was), so that a file that is not what it claims is not echoed.

    >>> snippet("x" * 100, 5)
    "'xxxx… (102 characters)"
    >>> snippet("12a"), snippet([1, 2])
    ("'12a'", '[1, 2]')
    """
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def check_file(path, what: str = "file", *, max_bytes: int | None = None, error=None) -> Path:
    """``path`` as a :class:`~pathlib.Path` once it is known to be a readable regular file of at
    most ``max_bytes`` bytes; otherwise the error says which of those it is not.

    Parameters
    ----------
    path : path-like
    what : str, default "file"
        What the file is, for messages (e.g. ``"surrogate file"``: "PATH: no such surrogate file").
    max_bytes : int, optional
        Size limit.
    error : type, optional
        Exception class of every problem (default: :class:`MissingFileError` for a missing
        file or a folder, :class:`DataError` otherwise).
    """
    path = Path(path)
    missing, bad = error or MissingFileError, error or DataError
    try:
        st = path.stat()
    except FileNotFoundError:
        raise missing(f"{path}: no such {what}") from None
    except NotADirectoryError:
        raise missing(f"{path}: no such {what} (a part of the path is a file, not a folder)") from None
    except OSError as exc:
        raise _open_error(exc, path, what, error) from None
    if path.is_dir():
        raise missing(f"{path} is a folder, not a {what}; give the path of the file itself")
    if not path.is_file():
        raise bad(f"{path} is not a regular file (a device, pipe or socket); give the path of a {what}")
    if max_bytes is not None and st.st_size > max_bytes:
        raise bad(
            f"{path}: {st.st_size / _MB:.1f} MB is larger than the {max_bytes / _MB:.0f} MB a {what} may "
            "have (the limits of sindyc_ev.safe_load); is this the right file?"
        )
    if not os.access(path, os.R_OK):
        raise bad(
            f"{path}: permission denied, this {what} cannot be read; make it readable (chmod u+r) or give another file"
        )
    return path


def _open_error(exc: OSError, path, what: str, error):
    """The error to raise for an ``OSError`` of reaching, opening or reading a file."""
    bad = error or DataError
    if isinstance(exc, PermissionError):
        return bad(
            f"{path}: permission denied, this {what} cannot be read; make it (and its folders) readable "
            "or give another file"
        )
    if isinstance(exc, IsADirectoryError):
        return (error or MissingFileError)(f"{path} is a folder, not a {what}; give the path of the file itself")
    return bad(f"{path}: this {what} cannot be read ({exc.strerror or exc})")


def read_text(path, what: str = "file", *, max_bytes: int = MAX_JSON_BYTES, error=None, encoding: str = "utf-8") -> str:
    """The text of a checked file (:func:`check_file`), decoded as UTF-8; at most ``max_bytes``
    bytes are read even if the file grows meanwhile."""
    path = check_file(path, what, max_bytes=max_bytes, error=error)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise _open_error(exc, path, what, error) from None
    if len(raw) > max_bytes:
        raise (error or DataError)(
            f"{path}: larger than the {max_bytes / _MB:.0f} MB a {what} may have; is this the right file?"
        )
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as exc:
        raise (error or DataError)(
            f"{path}: not a UTF-8 text file (byte {exc.start} is {raw[exc.start]:#04x}); is this the right {what}?"
        ) from None


def _depth(obj, limit: int) -> int | None:
    """The nesting depth of a parsed JSON value if above ``limit`` (else None), without recursion."""
    stack = [(obj, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > limit:
            return depth
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list)))
    return None


def check_integers(data, source, error=None) -> None:
    """Refuse an integer beyond :data:`MAX_INTEGER` anywhere in parsed JSON or TOML ``data``,
    naming the file (``source``) and the key, not the number."""
    stack = [(data, "")]
    while stack:
        node, where = stack.pop()
        if isinstance(node, dict):
            stack.extend((v, f"{where}.{k}" if where else str(k)) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, f"{where}[{i}]") for i, v in enumerate(node))
        elif isinstance(node, int) and not isinstance(node, bool) and abs(node) > MAX_INTEGER:
            raise (error or DataError)(
                f"{source}: {snippet(where or 'the value')[1:-1]} is an integer of more than "
                f"{len(str(MAX_INTEGER))} digits, beyond the 64-bit range every sindyc-ev "
                "value fits in; is this the right file?"
            )


def read_json(
    path, what: str = "file", *, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH, error=None
):
    """The parsed content of a JSON file, checked by :func:`check_file` and for size and depth.

    Raises
    ------
    MissingFileError
        No such file, or a folder (unless ``error`` is given).
    DataError
        Unreadable, larger than ``max_bytes``, not UTF-8, not JSON, nested deeper than
        ``max_depth`` (or ``error``, if given).
    """
    text = read_text(path, what, max_bytes=max_bytes, error=error)
    name = Path(path)
    deep = (error or DataError)(
        f"{name}: JSON nested deeper than {max_depth} levels; sindyc-ev's files nest "
        "at most a few levels — this is not a file sindyc-ev wrote"
    )
    try:
        data = json.loads(text)
    except RecursionError:
        raise deep from None
    except json.JSONDecodeError as exc:
        raise (error or DataError)(
            f"{name}: not valid JSON ({exc.msg} at line {exc.lineno}, column "
            f"{exc.colno}, near {snippet(exc.doc[exc.pos : exc.pos + SNIPPET_CHARS])})"
        ) from None
    except ValueError:  # an integer of more than 4300 digits (sys.get_int_max_str_digits)
        raise (error or DataError)(
            f"{name}: holds an integer of thousands of digits, beyond the 64-bit range "
            "every sindyc-ev value fits in; is this the right file?"
        ) from None
    if _depth(data, max_depth) is not None:
        raise deep
    check_integers(data, name, error)
    return data


def read_csv_rows(
    path, what: str = "file", *, max_rows: int = MAX_CSV_ROWS, max_bytes: int = MAX_CSV_BYTES, error=None
) -> tuple[list[str], list[list[str]], list[int]]:
    """The header, the non-blank data rows and their line numbers of a CSV file.

    The file is checked by :func:`check_file` (size at most ``max_bytes``) and read as UTF-8
    (a byte-order mark is dropped); a header is ``[]`` for an empty file. Blank rows are
    skipped; cells are returned as they are (not stripped).

    Raises
    ------
    MissingFileError, DataError (or ``error``)
        As :func:`check_file`; more than ``max_rows`` data rows; not UTF-8 text; a field longer
        than :data:`MAX_CSV_FIELD_CHARS`; anything else the ``csv`` module refuses.
    """
    path = check_file(path, what, max_bytes=max_bytes, error=error)
    bad = error or DataError
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise _open_error(exc, path, what, error) from None
    with fh:
        reader = csv.reader(fh)
        try:
            return _collect(reader, path, what, max_rows, bad)
        except csv.Error as exc:
            if "field larger than field limit" in str(exc):
                raise bad(
                    f"{path}, line {reader.line_num}: a field longer than {MAX_CSV_FIELD_CHARS:,} characters; "
                    f"a CSV of numbers never has one — is this the right {what}?"
                ) from None
            raise bad(f"{path}, line {reader.line_num}: not a readable CSV file ({exc})") from None
        except UnicodeDecodeError:
            raise bad(
                f"{path}: not a UTF-8 text file (line {reader.line_num + 1} holds a byte that is not UTF-8); "
                f"is this the right {what}?"
            ) from None
        except OSError as exc:
            raise _open_error(exc, path, what, error) from None


def _collect(reader, path: Path, what: str, max_rows: int, bad) -> tuple[list[str], list[list[str]], list[int]]:
    """Header, non-blank rows and their line numbers from a ``csv.reader``, at most ``max_rows`` rows."""
    header = next(reader, None) or []
    rows: list[list[str]] = []
    lines: list[int] = []
    for row in reader:
        if any(cell.strip() for cell in row):
            if len(rows) == max_rows:
                raise bad(
                    f"{path}: more than {max_rows:,} data rows, the most a {what} may have (the limits "
                    "of sindyc_ev.safe_load); shorten or split it"
                )
            rows.append(row)
            lines.append(reader.line_num)
    return header, rows, lines
