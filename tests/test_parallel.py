"""sindyc_ev.parallel: the one place where the toolkit's and the EV campaign's tasks are spread."""

import pytest

from sindyc_ev.errors import ParameterError
from sindyc_ev.parallel import check_jobs, map_tasks


class _InterruptedClient:
    """A Dask client whose gather is interrupted (as by SIGTERM); records what was cancelled."""

    def __init__(self):
        self.cancelled = None

    def submit(self, fn, *args, pure=True):
        return (fn, args)

    def gather(self, futures):
        raise KeyboardInterrupt

    def cancel(self, futures, force=False):
        self.cancelled = (list(futures), force)


def test_an_interrupted_dask_map_cancels_its_tasks_on_the_cluster():
    client = _InterruptedClient()
    with pytest.raises(KeyboardInterrupt):
        map_tasks(pow, [(2, 3), (3, 2)], client=client)
    assert client.cancelled == ([(pow, (2, 3)), (pow, (3, 2))], True)


@pytest.mark.parametrize("jobs", [0, -2, 1.5, True, "2"])
def test_jobs_is_a_positive_integer_or_minus_one(jobs):
    with pytest.raises(ParameterError, match=r"--jobs must be a positive integer or -1 \(all cores\)"):
        check_jobs(jobs, "--jobs")
    assert check_jobs(-1) == -1 and check_jobs(3) == 3


@pytest.mark.skipif(not hasattr(__import__("os"), "sched_setaffinity"), reason="no affinity masks here")
def test_every_core_means_the_cores_this_process_may_use():
    """``-1`` / the default thread count follow the process's affinity mask (and a container's quota, as
    joblib counts them), not the machine's core count: a process pinned to one core gets one worker."""
    import subprocess
    import sys

    code = (
        "import os; os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]}); "
        "from sindyc_ev.parallel import usable_cores; from sindyc_ev.ev.study import resolve_jobs; "
        "print(usable_cores(), resolve_jobs(-1), resolve_jobs(3))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "1", "3"]
