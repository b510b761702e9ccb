"""Do two study folders (``sindyc-ev run --out A`` and ``--out B``) hold the same results?

Compares every JSON and CSV file of the two folders, value by value and exactly (floats bit for
bit), ignoring only what measures or names the run itself: wall and solve times (keys and CSV
columns ``timing``, ``timing_s``, ``wall_s`` and those ending in ``_time_s``, ``_wall_s`` or
``_ms``), the creation date, the command line, the package versions, the run folder's manifest
and the number of worker processes. A file present in one folder only is a
difference. Used to prove that ``run --jobs N`` changes nothing but the wall time.

    .venv/bin/python benchmarks/diff_study.py DIR_A DIR_B

Prints each difference (``file: key path: a != b``) and exits 1 if there is any, 0 otherwise.
"""

from __future__ import annotations

import csv
import io
import json
import re
import sys
from pathlib import Path

#: Keys (and CSV columns) whose values are measured times or describe the run, not its results.
TIMING_KEY = re.compile(r"^(timing|timing_s|wall_s)$|_time_s$|_wall_s$|_ms$")
#: Keys of the summary that name the run (when, how), not its results.
RUN_KEYS = {"created_utc", "command", "jobs", "versions"}
#: Files that describe the run folder itself.
SKIP_FILES = {"MANIFEST.json", ".sindyc-ev-run.json"}


def _is_timing(key: str) -> bool:
    return bool(TIMING_KEY.search(key)) or key in RUN_KEYS


def _walk(a, b, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if _is_timing(str(k)):
                continue
            if k not in a or k not in b:
                out.append(f"{where}.{k}: only in {'B' if k not in a else 'A'}")
                continue
            _walk(a[k], b[k], f"{where}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: {len(a)} items != {len(b)} items")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            _walk(x, y, f"{where}[{i}]", out)
    elif a != b and not (a != a and b != b):  # NaN == NaN here: both runs wrote the same NaN
        out.append(f"{where}: {a!r} != {b!r}")


def _csv_rows(text: str) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(text)))
    return (rows[0], rows[1:]) if rows else ([], [])


def diff_files(a: Path, b: Path, rel: str) -> list[str]:
    """The differences between two JSON or CSV files (``rel``: the name printed)."""
    out: list[str] = []
    if a.suffix == ".json":
        _walk(json.loads(a.read_text()), json.loads(b.read_text()), rel, out)
        return out
    head_a, rows_a = _csv_rows(a.read_text())
    head_b, rows_b = _csv_rows(b.read_text())
    if head_a != head_b:
        return [f"{rel}: columns {head_a} != {head_b}"]
    keep = [i for i, col in enumerate(head_a) if not _is_timing(col)]
    if len(rows_a) != len(rows_b):
        return [f"{rel}: {len(rows_a)} rows != {len(rows_b)} rows"]
    for n, (ra, rb) in enumerate(zip(rows_a, rows_b)):
        bad = [head_a[i] for i in keep if ra[i] != rb[i]]
        if bad:
            out.append(f"{rel}: row {n + 1} differs in {bad}")
            if len(out) >= 5:
                out.append(f"{rel}: ... (more rows differ)")
                break
    return out


def diff_studies(a: str | Path, b: str | Path) -> list[str]:
    """Every difference of results between the study folders ``a`` and ``b`` (empty: the same)."""
    a, b = Path(a), Path(b)
    files_a = {p.relative_to(a).as_posix() for p in a.rglob("*") if p.suffix in (".json", ".csv")}
    files_b = {p.relative_to(b).as_posix() for p in b.rglob("*") if p.suffix in (".json", ".csv")}
    out = [f"{f}: only in {'A' if f in files_a else 'B'}" for f in sorted(files_a ^ files_b)]
    for rel in sorted(files_a & files_b):
        if Path(rel).name not in SKIP_FILES:
            out.extend(diff_files(a / rel, b / rel, rel))
    return out


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print(__doc__.strip().splitlines()[0], "\nusage: diff_study.py DIR_A DIR_B", file=sys.stderr)
        return 2
    diffs = diff_studies(*args)
    for line in diffs:
        print(line)
    n = len({p for a in args for p in Path(a).rglob("*") if p.suffix in (".json", ".csv")})
    print(f"{len(diffs)} difference(s) between {args[0]} and {args[1]} ({n} JSON/CSV files compared)")
    return 1 if diffs else 0


if __name__ == "__main__":
    raise SystemExit(main())
