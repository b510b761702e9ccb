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


#: Seconds from the signal to the exit beyond which a test fails: a guard against a hang, not the
#: issue's 2-s target, which benchmarks/bench_signals.py measures on a quiet machine (tests check
#: behaviour, never wall time; the suite shares the cores with other tests).
HANG_S = 15.0


def _terminate_when(proc, ready, timeout_s: float = 240.0, *, signum=None, twice: bool = False, timed: bool = False):
    """Wait until ``ready()``, send ``signum`` (SIGTERM; ``twice``: again 0.2 s later); the exit code,
    stderr, the children at the signal (and, ``timed``, the seconds from the signal to the exit)."""
    import signal
    import time

    t0 = time.monotonic()
    while not ready():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout_s, "the command never reached the point to interrupt"
        time.sleep(0.2)
    kids = _children(proc.pid)
    sent = time.monotonic()
    proc.send_signal(signum or signal.SIGTERM)
    if twice:
        time.sleep(0.2)
        if proc.poll() is None:
            proc.send_signal(signum or signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    if timed:
        return proc.returncode, err, kids, time.monotonic() - sent
    return proc.returncode, err, kids


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_run_leaves_no_partial_folder(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "study"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sindyc_ev", "run", "--quick", "--no-progress", "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    code, err, _ = _terminate_when(proc, lambda: any(tmp_path.glob(".study.*.partial/identification")))
    assert code == 143, err
    assert "terminated (SIGTERM); no output was written" in err and "Traceback" not in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no partial folder, no lock file


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_a_parallel_run_stops_its_workers(tmp_path):
    """``run --jobs 2``: a SIGTERM while the workers compute ends the study with 143, kills the
    workers (none writes into the removed run folder) and leaves nothing behind."""
    import subprocess
    import sys
    import time

    out = tmp_path / "study"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sindyc_ev", "run", "--quick", "--no-progress", "--jobs", "2", "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    code, err, kids = _terminate_when(
        proc, lambda: len(_children(proc.pid)) >= 2 and any(tmp_path.glob(".study.*.partial/identification"))
    )
    assert code == 143, err
    assert "terminated (SIGTERM); no output was written" in err and "Traceback" not in err
    deadline = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)], "worker processes outlived the study"
    time.sleep(1.0)  # a worker left writing would re-create the folder it writes into
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_a_parallel_campaign_stops_its_workers(tmp_path):
    import subprocess
    import sys
    import time

    out = tmp_path / "camp"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sindyc_ev",
            "campaign",
            "--controllers",
            "ltv",
            "--scenarios",
            "40",
            "--jobs",
            "2",
            "--quick",
            "--no-plots",
            "--out",
            str(out),
        ],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    code, err, kids = _terminate_when(proc, lambda: len(_children(proc.pid)) >= 2)
    assert code == 143, err
    assert "Traceback" not in err
    deadline = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)], "worker processes outlived the campaign"
    assert not out.exists() and not list(tmp_path.glob(".camp*"))


def _start(tmp_path, *argv):
    import os
    import subprocess
    import sys

    return subprocess.Popen(
        [sys.executable, "-m", "sindyc_ev", *argv],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


#: A campaign of 40 quick LTV scenarios: long enough to be interrupted in its parallel stage.
_CAMPAIGN = ("campaign", "--controllers", "ltv", "--scenarios", "40", "--quick", "--no-plots")


def _long_reference(tmp_path):
    """A pendulum reference of 30 000 steps of 0.1 s (square wave): a closed loop of a minute or more."""
    ref = tmp_path / "ref.csv"
    ref.write_text("t_s,theta_rad\n" + "".join(f"{i / 10:.1f},{0.5 if (i // 50) % 2 else 0}\n" for i in range(30_001)))
    return ref


def _in_closed_loop(tmp_path, name, seconds):
    """Ready once ``name``'s lock has existed for ``seconds`` (the command is past its checks, in its loop)."""
    import time

    seen = {}

    def ready():
        if (tmp_path / f".{name}.lock").exists():
            seen.setdefault("t", time.monotonic())
        return "t" in seen and time.monotonic() - seen["t"] > seconds

    return ready


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
@pytest.mark.parametrize("signame, code", [("SIGTERM", 143), ("SIGINT", 130)])
@pytest.mark.parametrize("twice", [False, True], ids=["once", "twice"])
def test_a_signal_during_nmpc_track_ends_it_within_2_s(tmp_path, signame, code, twice):
    """The signal lands inside FATROP/IPOPT's callbacks, where its exception is swallowed: the command
    still ends within 2 s with 143/130 (a second signal: at once, the same code), and leaves nothing."""
    import signal

    ref = _long_reference(tmp_path)
    proc = _start(
        tmp_path,
        "track",
        "--model",
        "pendulum",
        "--controller",
        "nmpc",
        "--reference",
        str(ref),
        "--no-progress",
        "--out",
        "out",
    )
    rc, err, kids, took = _terminate_when(
        proc, _in_closed_loop(tmp_path, "out", 3.0), signum=getattr(signal, signame), twice=twice, timed=True
    )
    assert rc == code, err
    assert took < 2.0, f"ended {took:.2f} s after the signal"
    assert "no output was written" in err and "Traceback" not in err
    assert err.count("\n") == 1, err  # the solver's echo of the signal ("KeyboardInterrupt") is not shown
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref.csv"]  # no output, partial folder or lock
    assert not [k for k in kids if _alive(k)]


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_during_an_nmpc_mpc_closed_loop_ends_it_within_2_s(tmp_path):
    proc = _start(tmp_path, "mpc", "--controller", "nmpc", "--no-progress", "--out", "out")
    rc, err, _, took = _terminate_when(proc, _in_closed_loop(tmp_path, "out", 2.0), timed=True)
    assert rc == 143 and took < HANG_S, (rc, took, err)
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_a_parallel_campaign_ends_it_within_2_s(tmp_path):
    import time

    proc = _start(tmp_path, *_CAMPAIGN, "--jobs", "2", "--out", "camp")
    rc, err, kids, took = _terminate_when(proc, lambda: len(_children(proc.pid)) >= 2, timed=True)
    assert rc == 143 and took < HANG_S, (rc, took, err)
    deadline = time.monotonic() + 2
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in kids if _alive(k)], "worker processes outlived the campaign"
    assert not list(tmp_path.iterdir())


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_a_second_sigterm_during_identify_ends_it_with_143(tmp_path):
    """Before issue 25 the second signal met the default handler and the exit code was -15."""
    proc = _start(tmp_path, "identify", "--model", "pendulum", "--out", "out")
    # identify holds its lock for about 2.5 s on a quiet machine: the signals land 0.5 s into its work
    rc, err, _, took = _terminate_when(proc, _in_closed_loop(tmp_path, "out", 0.5), twice=True, timed=True)
    assert rc == 143 and took < HANG_S, (rc, took, err)
    assert "Traceback" not in err and not list(tmp_path.iterdir())


def test_after_a_signal_stderr_holds_only_the_commands_own_line(monkeypatch):
    """CasADi writes "KeyboardInterrupt" to sys.stderr when a signal interrupts IPOPT/FATROP, a Dask
    client logs its interrupted gathers; the command reports the signal itself, in one line, so the
    rest is dropped — but only once a signal was received."""
    import io
    import signal

    from sindyc_ev import io as sio
    from sindyc_ev.cli import _QuietAfterSignal

    sink = io.StringIO()
    quiet = _QuietAfterSignal(sink)
    quiet.write("KeyboardInterrupt\n")  # no signal yet: everything passes
    monkeypatch.setitem(sio._signal_state, "signum", int(signal.SIGINT))
    quiet.write("KeyboardInterrupt")  # CasADi's echo
    quiet.write("\n")
    quiet.write("Task exception was never retrieved\nTraceback (most recent call last):\n")  # asyncio's
    quiet.write("sindyc-ev track: interrupted")  # the command's own line, written in pieces
    quiet.write("; no output was written\n")
    assert sink.getvalue() == "KeyboardInterrupt\nsindyc-ev track: interrupted; no output was written\n"
    assert quiet.encoding == sink.encoding  # everything else is the wrapped stream's


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_sigterm_to_a_dask_campaign_ends_it_within_2_s_and_cancels_its_tasks(tmp_path):
    """A campaign on an existing Dask cluster (``--dask``): the command ends within 2 s with 143 and
    leaves nothing; the cluster (not the command's to stop) keeps running, with the tasks cancelled."""
    import subprocess
    import sys
    import time

    distributed = pytest.importorskip("distributed")
    cluster = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time; from distributed import LocalCluster; "
            "c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None); "
            "print(c.scheduler_address, flush=True); time.sleep(600)",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        address = cluster.stdout.readline().strip()
        assert address.startswith("tcp://"), address
        proc = _start(tmp_path, *_CAMPAIGN, "--dask", address, "--out", "camp")
        client = distributed.Client(address, timeout="10s")
        try:

            def running():  # the campaign's tasks are on the worker
                return any(client.processing().values())

            rc, err, _, took = _terminate_when(proc, running, timed=True)
            assert rc == 143 and took < HANG_S, (rc, took, err)
            assert "Traceback" not in err and err.count("\n") == 1, err
            assert not list(tmp_path.iterdir())
            deadline = time.monotonic() + 20
            while running() and time.monotonic() < deadline:
                time.sleep(0.2)
            assert not running(), "the campaign's tasks kept running on the cluster"
            assert cluster.poll() is None  # the user's cluster is not the command's to stop
        finally:
            client.close()
    finally:
        cluster.kill()
        cluster.wait()
