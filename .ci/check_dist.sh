#!/usr/bin/env bash
# The release as a user gets it: build the sdist and the wheel, install the wheel into a fresh
# virtual environment outside the checkout, and run the quick study and the notebooks from a temporary
# directory. Called by `make test` (the README's test command).
#   usage: .ci/check_dist.sh [PYTHON]   (PYTHON: the project's venv python, with `build`)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PY="${1:-$ROOT/.venv/bin/python}"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/sindyc_ev_dist.XXXXXX")"
trap 'rm -rf "$WORK"' EXIT
step() { printf '\n== check_dist: %s (%ss)\n' "$1" "$SECONDS"; }

step "build sdist and wheel (the wheel from the sdist)"
"$PY" -m build --outdir "$WORK/dist" "$ROOT" > "$WORK/build.log" 2>&1 || { cat "$WORK/build.log"; exit 1; }
if grep -iE "deprecat|SetuptoolsWarning|no files found matching" "$WORK/build.log"; then
    echo "check_dist: the build printed the warnings above (deprecated metadata, or a MANIFEST.in line matching nothing)"; exit 1
fi
WHEEL="$(ls "$WORK"/dist/*.whl)"
SDIST="$(ls "$WORK"/dist/*.tar.gz)"
echo "built $(basename "$SDIST") and $(basename "$WHEEL")"
for f in sindyc_ev/py.typed sindyc_ev/ev/data/cycles/ftp75.csv sindyc_ev/ev/data/cycles/LICENSE-fastsim \
         sindyc_ev/ev/data/epa/22-tstcar-ev.csv sindyc_ev/ev/data/identification/general_small/dataset.json; do
    "$PY" - "$WHEEL" "$f" <<'PYEOF'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
if sys.argv[2] not in names:
    sys.exit(f"check_dist: {sys.argv[2]} is not in the wheel")
PYEOF
done
"$PY" - "$SDIST" <<'PYEOF'
import sys, tarfile
names = tarfile.open(sys.argv[1]).getnames()
for need in ("datasets/PROVENANCE.md", "datasets/make_cycles.py", "LICENSE", "CHANGELOG.md",
             "sindyc_ev/ev/data/cycles/ftp75.csv", "tests/conftest.py"):
    if not any(n.endswith("/" + need) for n in names):
        sys.exit(f"check_dist: {need} is not in the sdist")
PYEOF

step "install the wheel into a fresh virtual environment"
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
"$VPY" -m pip install -q --upgrade pip
"$VPY" -m pip install -q "$WHEEL[test]"
mkdir "$WORK/run"
cd "$WORK/run"
"$VPY" - <<'PYEOF'
import sys, sindyc_ev
from pathlib import Path
where = Path(sindyc_ev.__file__).resolve()
if "site-packages" not in where.parts:
    sys.exit(f"check_dist: sindyc_ev imported from {where}, not from the installed wheel")
print("sindyc_ev", sindyc_ev.__version__, "from", where.parent)
PYEOF

step "fast start and python -m sindyc_ev"
"$WORK/venv/bin/sindyc-ev" --help > /dev/null
"$VPY" -m sindyc_ev --version
"$VPY" - <<'PYEOF'
import subprocess, sys
heavy = ("pysindy", "sklearn", "cvxpy", "casadi", "scipy", "matplotlib", "osqp", "daqp")
code = f"import sys; from sindyc_ev.cli import build_parser; build_parser(); print([m for m in {heavy!r} if m in sys.modules])"
out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
if out != "[]":
    sys.exit(f"check_dist: building the CLI parser imported {out}")
PYEOF

step "sindyc-ev run --quick from a temporary directory"
"$WORK/venv/bin/sindyc-ev" run --quick --out study --no-progress > run.log 2>&1 || { tail -40 run.log; exit 1; }
tail -3 run.log
test -s study/report.md && test -s study/summary.json

step "the notebooks' quick paths, from a temporary directory, on the installed package"
cp -r "$ROOT/tests" "$WORK/tests"
cp -r "$ROOT/notebooks" "$WORK/notebooks"
"$VPY" -m pytest -q -p no:cacheprovider "$WORK"/tests/notebooks

# the documentation site is built from the checkout by tests/test_docs_site.py (its sources, docs/ and
# notebooks/, are not part of the installed package)
step "done"
