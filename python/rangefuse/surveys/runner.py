"""Where the survey's tasks run: in this process one after another, or on a Dask cluster.

Both runners take the same calls (a function and its argument tuples) and return the results in
the given order, with a tqdm bar that advances as tasks finish. On Dask each call is one task
(named ``<stage>-<i>``, as the dashboard shows it); a task whose worker dies is run again by
the scheduler (``distributed.scheduler.allowed-failures``, 3 by default), on the same inputs.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import sys
from typing import Any, Callable, Iterator, List, Optional, Sequence, Tuple

from ..errors import InvalidInputError, MissingDependencyError


def _bar(total: int, desc: str, progress: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="task", file=sys.stderr, disable=not progress or None)


class SerialRunner:
    """Runs each task in this process, in order (the reference the distributed runs match)."""

    workers = 1
    dashboard = ""
    description = "serial"

    def __init__(self, progress: bool = False) -> None:
        self.progress = progress

    def map(self, fn: Callable[..., Any], calls: Sequence[Tuple], stage: str) -> List[Any]:
        """``[fn(*args) for args in calls]`` with a progress bar."""
        out = []
        with _bar(len(calls), stage, self.progress) as bar:
            for args in calls:
                out.append(fn(*args))
                bar.update(1)
        return out


class DaskRunner:
    """Runs each call as one task on a ``distributed.Client``."""

    def __init__(self, client: Any, progress: bool = False, description: str = "") -> None:
        self.client = client
        self.progress = progress
        self.dashboard = str(getattr(client, "dashboard_link", "") or "")
        self.description = description or str(getattr(client.scheduler, "address", "dask"))
        self._run = secrets.token_hex(4)

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def map(self, fn: Callable[..., Any], calls: Sequence[Tuple], stage: str) -> List[Any]:
        """Submit every call, follow them to completion, return the results in order (a
        task's own exception is raised here)."""
        from distributed import as_completed

        futures = [
            self.client.submit(fn, *args, key=f"{stage}-{i}-{self._run}", pure=False)
            for i, args in enumerate(calls)
        ]
        with _bar(len(futures), stage, self.progress) as bar:
            for _ in as_completed(futures):
                bar.update(1)
        results = [f.result() for f in futures]
        for f in futures:
            f.release()
        return results


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise MissingDependencyError(
            "surveys on Dask need dask.distributed: pip install 'rangefuse[dask]' "
            "(or run serially: workers=0 / --workers 0)"
        ) from None
    return distributed


@contextlib.contextmanager
def open_runner(
    workers: Optional[int] = None,
    scheduler: Optional[str] = None,
    client: Any = None,
    progress: bool = False,
) -> Iterator[Any]:
    """The runner of a survey: ``client`` as given; else a ``distributed.Client`` of
    ``scheduler`` (``tcp://host:8786``); else ``workers == 0``: serial; else a
    ``LocalCluster`` of ``workers`` processes (default: the CPUs), one thread each. A cluster
    or client opened here is closed at the end."""
    if client is not None:
        yield DaskRunner(client, progress)
        return
    if scheduler is not None and workers is not None:
        raise InvalidInputError("give `--workers` or `--scheduler`, not both")
    if scheduler is None and workers == 0:
        yield SerialRunner(progress)
        return
    if workers is not None and (isinstance(workers, bool) or workers < 0):
        raise InvalidInputError(f"`--workers` must be >= 0, got {workers}")
    distributed = _distributed()
    if scheduler is not None:
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise InvalidInputError(
                f"`--scheduler` must be an address such as tcp://host:8786, got {scheduler!r}"
            )
        try:
            c = distributed.Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InvalidInputError(f"`--scheduler` {scheduler}: cannot connect ({exc})") from None
        with c:
            yield DaskRunner(c, progress, scheduler)
        return
    import os

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    n = workers or cpus or 1
    with distributed.LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
        silence_logs=logging.ERROR,
    ) as cluster, distributed.Client(cluster) as c:  # fmt: skip
        yield DaskRunner(c, progress, f"LocalCluster of {n} worker processes")


__all__ = ["DaskRunner", "SerialRunner", "open_runner"]
