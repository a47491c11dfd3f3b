"""Where the runs of a study are computed: processes on this machine or a Dask cluster.

An executor applies a module-level function to each item of a list and yields one `Outcome` per
item as it completes (completion order; `Outcome.index` says which item). The function runs
inside `attempt`, which turns an exception into its traceback text, so a failing item comes back
as data like the others and never stops them. Items and values travel by pickle, so they must be
plain data (numbers, strings, arrays, dataclasses of those): a worker reads no file of the
client's and the client writes every result itself.

- `LocalExecutor(jobs)`: in this process (one job, or one item), else a process pool of `jobs`.
- `DaskExecutor(address)`: each item one task on the `dask.distributed` scheduler at
  `address`; needs the optional extra ``pip install 'kilc-gcs[cluster]'`` on the client and on
  every worker (the same kilc-gcs version: `DaskExecutor.check_workers`).
"""

from __future__ import annotations

import importlib.metadata
import os
import socket
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

CLUSTER_EXTRA = "kilc-gcs[cluster]"
"""The optional dependency set that brings dask.distributed."""
DISTRIBUTION = "kilc-gcs"


class ExecutorError(RuntimeError):
    """An executor that cannot run: a missing extra, an unreachable scheduler, no workers."""


@dataclass(frozen=True)
class Outcome:
    """What one item gave: its index in the submitted list, the function's value, or the
    traceback text of its failure, and where it ran ("host pid N")."""

    index: int
    value: Any = None
    error: str | None = None
    where: str = ""

    @property
    def ok(self) -> bool:
        return self.error is None


def attempt(fn: Callable[[Any], Any], index: int, item: Any) -> Outcome:
    """``fn(item)`` as an `Outcome` (runs on the worker): its value, or its traceback."""
    where = f"{socket.gethostname()} pid {os.getpid()}"
    try:
        return Outcome(index, fn(item), None, where)
    except Exception:
        return Outcome(index, None, traceback.format_exc(), where)


def _lost(index: int, exc: BaseException, where: str, tb: Any = None) -> Outcome:
    """The outcome of an item whose worker failed around it (died, or could not load it)."""
    text = "".join(traceback.format_exception(type(exc), exc, tb or exc.__traceback__))
    return Outcome(index, None, text, where)


class LocalExecutor:
    """Items in this process (``jobs == 1`` or a single item) or in a pool of ``jobs``
    processes on this machine."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ExecutorError(f"jobs: must be >= 1, got {jobs}")
        self.jobs = jobs

    def in_process(self, n_items: int) -> bool:
        """Whether `run` calls the function in this process for ``n_items`` items."""
        return self.jobs == 1 or n_items <= 1

    def describe(self, n_items: int) -> str:
        if self.in_process(n_items):
            return "local, in process"
        return f"local, {min(self.jobs, n_items)} processes"

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[Outcome]:
        if self.in_process(len(items)):
            for i, item in enumerate(items):
                yield attempt(fn, i, item)
            return
        pool = ProcessPoolExecutor(max_workers=min(self.jobs, len(items)))
        try:
            futures = {pool.submit(attempt, fn, i, item): i for i, item in enumerate(items)}
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:  # the process died (BrokenProcessPool), unpicklable
                    yield _lost(futures[fut], exc, "local process pool")
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        pass

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def import_distributed() -> Any:
    """The `distributed` package, or an ExecutorError naming the extra that installs it."""
    try:
        import distributed
    except ImportError as exc:
        raise ExecutorError(
            f"--executor dask needs dask.distributed, which is not installed ({exc}): "
            f"pip install '{CLUSTER_EXTRA}'"
        ) from None
    return distributed


class DaskExecutor:
    """Each item one task on a `dask.distributed` cluster, connected and checked on
    construction (`check_workers`).

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``.
        connect_timeout: seconds to reach the scheduler.
        worker_timeout: seconds to wait for the first worker to join.
    """

    def __init__(
        self, address: str, connect_timeout: float = 10.0, worker_timeout: float = 30.0
    ) -> None:
        distributed = import_distributed()
        self.address = address
        self.worker_timeout = worker_timeout
        self._distributed = distributed
        try:
            self.client = distributed.Client(
                address, timeout=f"{connect_timeout}s", set_as_default=False
            )
        except (OSError, TimeoutError, ValueError) as exc:
            raise ExecutorError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        try:
            self.versions = self.check_workers()
        except BaseException:
            self.client.close()
            raise

    def in_process(self, n_items: int) -> bool:
        return False

    def describe(self, n_items: int) -> str:
        return f"dask {self.address}"

    def check_workers(self) -> dict[str, str]:
        """Wait for a worker, then check that the scheduler (which unpickles the tasks) and
        every worker have this kilc-gcs version; returns {worker address or "the scheduler":
        version}. Raises ExecutorError naming the one without it."""
        try:
            self.client.wait_for_workers(1, timeout=self.worker_timeout)
        except TimeoutError:
            raise ExecutorError(
                f"no worker joined the Dask scheduler at {self.address} within "
                f"{self.worker_timeout:g} s (start some with: dask worker {self.address})"
            ) from None
        try:
            mine = importlib.metadata.version(DISTRIBUTION)
        except importlib.metadata.PackageNotFoundError:
            mine = None
        found = self.client.run(importlib.metadata.version, DISTRIBUTION, on_error="return")
        try:
            found["the scheduler"] = self.client.run_on_scheduler(
                importlib.metadata.version, DISTRIBUTION
            )
        except Exception as exc:
            found["the scheduler"] = exc
        versions = {}
        for name, version in sorted(found.items()):
            worker = name if name == "the scheduler" else f"worker {name}"
            if isinstance(version, BaseException):
                raise ExecutorError(
                    f"{worker}: {DISTRIBUTION} is not installed there "
                    f"(pip install '{CLUSTER_EXTRA}' on the scheduler and every worker)"
                )
            if mine is not None and version != mine:
                raise ExecutorError(
                    f"{worker}: {DISTRIBUTION} {version}, this client has {mine} "
                    "(install the same version everywhere, or the numbers may differ)"
                )
            versions[name] = version
        return versions

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[Outcome]:
        tag = uuid.uuid4().hex[:8]
        futures = [
            self.client.submit(attempt, fn, i, item, key=f"gcs-run-{tag}-{i}", pure=False)
            for i, item in enumerate(items)
        ]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in self._distributed.as_completed(futures, loop=self.client.loop):
                try:
                    outcome = fut.result()
                except Exception as exc:  # the worker died (KilledWorker) or could not load it
                    outcome = _lost(index[fut.key], exc, f"dask {self.address}", fut.traceback())
                fut.release()  # the cluster forgets the result once it is here
                yield outcome
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
