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
