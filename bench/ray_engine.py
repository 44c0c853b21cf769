"""Headless studies on Ray (issue 17): the seeds of a run in parallel, every simulation a Ray task,
on a local Ray of this machine's cores or on a cluster.

`ray_session(address)` connects (`app.ray_cluster`): "local" starts a Ray on this machine
(loopback only, the machine's cores, no dashboard), "auto" joins the cluster this machine
belongs to, "host:port" a head node and "ray://host:port" one through Ray Client; a Ray
this process is already connected to is used as it is (and left running).
`engine_map(workers, address)` is the one map the benchmarks take: a local process pool,
or Ray tasks when an address is given. Ray is the `ray` package (the project's optional
extra `.[ray]`), imported only here and only when asked for, so that the local process
pool, the default, never loads it.

`run_seeds_on_ray` runs each seed's study (`bench.experiment.SeedStudy.run`) as a Ray
task; inside it, the study's map over a batch (`RayMap`) submits each simulation as a task
of its own and gathers the results in order. A task blocked on its simulations gives its
CPU back to Ray while it waits (Ray's rule for `ray.get` inside a task), so seeds and
simulations share the cluster's cores. The figures are the local run's for the same seeds:
each study draws from its own seeded generators, and a map's results come back in the
order of its jobs whatever node ran them. A progress bar counts the simulations finished
across the cluster, a batch or an evaluation at a time (each `RayMap` reports them to one
`Progress` actor, which the driver polls). The workers of a cluster import the project's
modules by name: each needs the same commit installed (`pip install '.[ray]'`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from app import ray_cluster
from app.learning.blas import single_threaded_blas
from app.ray_cluster import LOCAL

if TYPE_CHECKING:
    from bench.experiment import SeedOutcome, SeedStudy

POLL_S = 0.5  # how often the driver reads the progress actor


@contextmanager
def ray_session(address: str, *, cpus: int | None = None) -> Iterator[int]:
    """Ray started ("local") or joined ("auto", "host:port", "ray://host:port") for the
    block (`app.ray_cluster.connect`); yields the cluster's CPUs. A local Ray is a new one
    (never a cluster RAY_ADDRESS names), on loopback only, and is shut down after the
    block; with `cpus` it has that many CPUs and its processes are pinned to that many of
    the machine's cores (they inherit this process's CPU affinity, restored after the
    block), so that a task blocked in `ray.get`, whose CPU Ray lends to other tasks,
    cannot make it use more cores than it has. A Ray this process is connected to already
    is used as it is and left running. ValueError without the `ray` package, or for a
    cluster it cannot join."""
    affinity = os.sched_getaffinity(0)
    if address == LOCAL and cpus is not None:
        if cpus > len(affinity):
            raise ValueError(f"asked for {cpus} CPUs; this process may use {len(affinity)}")
        os.sched_setaffinity(0, sorted(affinity)[:cpus])
    try:
        connected = ray_cluster.connect(address, cpus=cpus)
    except ValueError:
        os.sched_setaffinity(0, affinity)
        raise
    try:
        yield ray_cluster.cluster_cpus()
    finally:
        if connected:
            ray_cluster.disconnect()
        os.sched_setaffinity(0, affinity)


class RayMap:
    """A map whose jobs run as Ray tasks: map(fn, *iterables) submits fn(*args) for each job
    (fn a module-level function) and returns the results in the jobs' order, reporting
    their number to the `progress` actor, if any."""

    def __init__(self, progress: Any = None) -> None:
        self.progress = progress
        self._task: Any = None  # the one remote function, made at the first call

    def __call__(self, fn: Callable[..., Any], *iterables: Iterable[Any]) -> list[Any]:
        import ray

        if self._task is None:
            self._task = ray.remote(num_cpus=1)(ray_cluster.in_worker)
        task = self._task.options(name=fn.__name__)
        refs = [task.remote(fn, *args) for args in zip(*iterables, strict=True)]
        results: list[Any] = ray.get(refs)
        if self.progress is not None:
            self.progress.add.remote(len(results))
        return results


Mapper = Callable[..., list[Any]]


@contextmanager
def engine_map(workers: int, ray_address: str | None) -> Iterator[tuple[Mapper, int]]:
    """A map over `workers` local processes (one BLAS thread each; the builtin map for 1),
    or, with `ray_address`, over Ray tasks on that Ray (`ray_session`); yields it with the
    number of workers it has."""
    if ray_address is not None:
        with ray_session(ray_address) as cpus:
            yield RayMap(), cpus
        return
    if workers <= 1:
        yield (lambda fn, *iterables: list(map(fn, *iterables))), 1
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=single_threaded_blas) as pool:
        yield (lambda fn, *iterables: list(pool.map(fn, *iterables))), workers


class Progress:
    """Simulations finished across the cluster (a Ray actor: `_progress_actor`)."""

    def __init__(self) -> None:
        self.done = 0

    def add(self, n: int) -> None:
        self.done += n

    def value(self) -> int:
        return self.done


def _progress_actor() -> Any:
    import ray

    return ray.remote(num_cpus=0)(Progress).remote()


def run_seeds_on_ray(
    study: SeedStudy, seeds: list[int], address: str, *, progress: bool = True
) -> tuple[list[SeedOutcome], int]:
    """Every seed's study as a Ray task, on the Ray `address` names (`ray_session`);
    returns the seeds' outcomes in the seeds' order and the cluster's CPUs."""
    import ray
    from tqdm import tqdm

    with ray_session(address) as cpus:
        counter = _progress_actor()

        @ray.remote(num_cpus=1)
        def one_seed(seed: int) -> SeedOutcome:
            single_threaded_blas()
            return study.run(seed, RayMap(counter), lambda: None)

        refs = [one_seed.remote(seed) for seed in seeds]
        with tqdm(unit="sim", disable=not progress, desc=f"experiment on Ray ({cpus} CPUs)") as bar:
            pending = list(refs)
            while pending:
                _, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_S)
                bar.n = int(ray.get(counter.value.remote()))
                bar.refresh()
        return list(ray.get(refs)), cpus
