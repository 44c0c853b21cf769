"""The server's trial pool on Ray (issue 17): `HANDOVER_RAY_ADDRESS` set, trial simulations
and A|B pair replays run as Ray tasks instead of in a local process pool.

`RayExecutor` is a `concurrent.futures.Executor`, so the dispatcher and the pair builds
use it as they use the process pool (`loop.run_in_executor`). Each call is one Ray task
of one CPU named after its function (its worker's process title is `ray::run_job` while
it runs), whose result comes back to this process; the jobs carry everything they need and
the results carry the files as bytes (`app.services.simulation`), so a worker on another
machine never needs the server's disk. The executor runs as many tasks at once as the
cluster has CPUs (`max_workers`).

Failures: an exception the function raised is re-raised as itself (a bad trial fails);
Ray losing the task (its worker or node died, the task was cancelled) is an
`InfrastructureError`, so the trial is queued again and counted against
`max_trial_attempts`. Ray's own retries are off (`max_retries=0`): the database's attempt
count is the one that counts, and a re-run is always a new claim under a new lease
(app.services.leases).

Shutting the executor down cancels the tasks it runs (their trials are released by the
dispatcher) and leaves the Ray: a local one stops, a cluster keeps running. Ray is
imported only when an executor is made.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any, TypeVar

from app import ray_cluster
from app.services.simulation import InfrastructureError

T = TypeVar("T")


class RayExecutor(Executor):
    """Ray tasks as an executor, on the Ray `address` names (`app.ray_cluster`); a local Ray
    gets `workers` CPUs."""

    def __init__(self, address: str, workers: int) -> None:
        self.address = address
        self._connected = ray_cluster.connect(address, cpus=workers)
        self.max_workers = workers if address == ray_cluster.LOCAL else ray_cluster.cluster_cpus()
        import ray

        self._ray = ray
        self._task = ray.remote(num_cpus=1, max_retries=0)(ray_cluster.in_worker)
        self._running: dict[int, Any] = {}  # id(future) -> its task's ObjectRef
        self._lock = threading.Lock()
        self._shut = False

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        if kwargs:
            raise TypeError("RayExecutor.submit takes positional arguments only")
        with self._lock:
            if self._shut:
                raise InfrastructureError("cannot submit a Ray task after shutdown")
            try:
                ref = self._task.options(name=fn.__name__).remote(fn, *args)
            except Exception as exc:  # Ray itself refused: the cluster is gone
                raise InfrastructureError(
                    f"cannot submit the Ray task {fn.__name__}: {type(exc).__name__}: {exc}"
                ) from exc
            out: Future[T] = Future()
            self._running[id(out)] = ref
        out.set_running_or_notify_cancel()
        ref.future().add_done_callback(lambda done: self._finish(out, done, fn.__name__))
        return out

    def _finish(self, out: Future[T], done: Future[Any], name: str) -> None:
        with self._lock:
            self._running.pop(id(out), None)
        from ray.exceptions import RayError, RayTaskError

        try:
            out.set_result(done.result())
        except RayTaskError as exc:  # the function raised: that exception, as it was
            cause = exc.cause
            out.set_exception(
                cause if isinstance(cause, Exception) else InfrastructureError(str(exc))
            )
        except (RayError, Exception) as exc:  # Ray lost the task: a worker or node died
            out.set_exception(
                InfrastructureError(f"the Ray task {name} was lost: {type(exc).__name__}: {exc}")
            )

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._shut = True
            refs = list(self._running.values())
        if cancel_futures or not wait:
            for ref in refs:
                with contextlib.suppress(Exception):  # a task that ended meanwhile
                    self._ray.cancel(ref, force=True)
        elif refs:
            self._ray.wait(refs, num_returns=len(refs))
        if self._connected:
            ray_cluster.disconnect()
            self._connected = False
