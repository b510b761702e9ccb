"""Operating-system signals (issue 14): a SIGTERM to ``sindyc-ev run`` or to a parallel campaign loses
nothing and leaves nothing behind (end to end, in a subprocess)."""

import pytest


# -- operating-system signals (issue 14): SIGTERM loses nothing and leaves nothing behind ------------
def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (read from /proc)."""
    import os

    kids = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            if ppid == pid:
                kids.add(int(entry))
    return kids | {g for k in kids for g in _children(k)}


def _alive(pid: int) -> bool:
    """The process runs (a zombie, dead but not yet reaped, does not count)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _terminate_when(proc, ready, timeout_s: float = 240.0):
    import signal
    import time

    t0 = time.monotonic()
    while not ready():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout_s, "the command never reached the point to interrupt"
        time.sleep(0.2)
    kids = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, err, kids


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_run_leaves_no_partial_folder(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, "-m", "sindyc_ev", "run", "--quick", "--no-progress", "--out", str(out)],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    code, err, _ = _terminate_when(proc, lambda: any(tmp_path.glob(".study.*.partial/identification")))
    assert code == 143, err
    assert "terminated (SIGTERM); no output was written" in err and "Traceback" not in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no partial folder, no lock file


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_a_parallel_campaign_stops_its_workers(tmp_path):
    import subprocess
    import sys
    import time

    out = tmp_path / "camp"
    proc = subprocess.Popen([sys.executable, "-m", "sindyc_ev", "campaign", "--controllers", "ltv", "--scenarios",
                             "40", "--jobs", "2", "--quick", "--no-plots", "--out", str(out)],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    code, err, kids = _terminate_when(proc, lambda: len(_children(proc.pid)) >= 2)
    assert code == 143, err
    assert "Traceback" not in err
    deadline = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)], "worker processes outlived the campaign"
    assert not out.exists() and not list(tmp_path.glob(".camp*"))
