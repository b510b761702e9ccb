"""Map a function over tasks in this process, on joblib's loky workers or on a Dask cluster.

The one place the toolkit spreads work over processes (the identification's threshold sweep and
ensemble, ``evaluate`` across trajectories; the simulation-error NLP's segments and the EV's inverse
dynamics run on CasADi's threads, :func:`map_threads`, sized by :func:`usable_cores`). The result is the
same list, in the order of the tasks, whatever the back end: each task is a pure function of its
arguments, so ``jobs=1``, ``jobs=N`` and a Dask cluster give identical numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from sindyc_ev.errors import ParameterError, UsageError

__all__ = [
    "map_threads",
    "check_jobs",
    "connect_dask",
    "map_tasks",
    "backend_name",
    "cancel_dask",
    "stop_loky_workers",
    "usable_cores",
]


def usable_cores() -> int:
    """The cores this process may use: the fewest of the machine's, its affinity mask's and its container's
    CPU quota (cgroups), as loky counts them for joblib's ``-1`` (``joblib.cpu_count``)."""
    from joblib import cpu_count

    return max(1, int(cpu_count()))


def map_threads(threads: int | None, n_items: int) -> tuple:
    """A CasADi ``map``'s extra arguments for ``n_items`` independent evaluations: ``("thread", n)`` on
    ``threads`` threads (None: :func:`usable_cores`), at most one per item; serial (``()``) for one. Each item is
    evaluated by the same code whichever thread runs it, so the results are the serial map's, bit for bit."""
    n = min(usable_cores() if threads is None else int(threads), int(n_items))
    return ("thread", n) if n > 1 else ()


def check_jobs(jobs, flag: str = "jobs") -> int:
    """``jobs`` as an int: a positive number of workers or -1 (all cores); otherwise a clear error."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs == 0 or jobs < -1:
        raise ParameterError(f"{flag} must be a positive integer or -1 (all cores), got {jobs!r}")
    return jobs


def connect_dask(address: str, timeout_s: float = 10.0):
    """A ``distributed.Client`` on ``address``, or a :class:`UsageError` saying it cannot be reached.

    Checked before any work. A Dask scheduler runs the pickled tasks it is given: connect only to a
    scheduler you trust (your own cluster).
    """
    try:
        from distributed import Client
    except ImportError as exc:
        raise UsageError("--dask needs the dask extra: pip install 'sindyc-ev[dask]'") from exc
    try:
        return Client(address, timeout=f"{timeout_s:g}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(
            f"cannot reach the Dask scheduler at {address!r} ({type(exc).__name__}: "
            f"{str(exc)[:120]}); start it (dask scheduler) or fix the address"
        ) from exc


def backend_name(jobs: int = 1, client=None) -> str:
    """``"serial"``, ``"joblib-loky(N)"`` or ``"dask(ADDRESS)"``: where :func:`map_tasks` runs."""
    if client is not None:
        return f"dask({client.scheduler.address})"
    return "serial" if jobs == 1 else f"joblib-loky({jobs})"


def map_tasks(fn: Callable[..., Any], tasks: Sequence[tuple], *, jobs: int = 1, client=None) -> list:
    """``[fn(*t) for t in tasks]``, in order, serially (``jobs=1``), on ``jobs`` loky workers or on
    the Dask ``client`` (which wins over ``jobs``).

    Parameters
    ----------
    fn : callable
        A module-level function (pickled for the workers).
    tasks : sequence of tuple
        The positional arguments of each call.
    jobs : int, default=1
        Worker processes of joblib's loky back end; -1: all cores.
    client : distributed.Client, optional
        An existing Dask client (e.g. :func:`connect_dask` or a ``LocalCluster``'s).
    """
    check_jobs(jobs)
    tasks = list(tasks)
    if client is not None:
        futures = [client.submit(fn, *t, pure=False) for t in tasks]
        try:
            return list(client.gather(futures))
        except BaseException:  # Ctrl-C, SIGTERM, a failed task: the cluster stops these tasks
            cancel_dask(client, futures)
            raise
    if jobs == 1 or len(tasks) <= 1:
        return [fn(*t) for t in tasks]
    from joblib import Parallel, delayed

    try:
        return list(Parallel(n_jobs=jobs, backend="loky")(delayed(fn)(*t) for t in tasks))
    except BaseException:  # Ctrl-C, SIGTERM (raised as KeyboardInterrupt), a failed task
        stop_loky_workers()
        raise


def cancel_dask(client, futures) -> None:
    """Cancel pending and running tasks on a Dask cluster (which is not ours to stop)."""
    try:
        client.cancel(futures, force=True)
    except Exception:  # noqa: BLE001 - best effort while the process is stopping anyway
        pass


def stop_loky_workers() -> None:
    """Kill joblib's reusable loky workers, so that none is left running after an interrupted map."""
    try:
        from joblib.externals.loky import reusable_executor

        # the executor joblib made, if any (get_reusable_executor() would make one of another kind,
        # which joblib's next Parallel would then reuse and fail on)
        executor = getattr(reusable_executor, "_executor", None)
        if executor is not None:
            executor.shutdown(wait=False, kill_workers=True)
    except Exception:  # noqa: BLE001 - best effort while the process is stopping anyway
        pass
