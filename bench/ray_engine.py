"""Headless studies on Ray (issue 17): the seeds of a run in parallel, every simulation a
Ray task, on a local Ray of this machine's cores or on a cluster.

`ray_session(address)` connects: "local" starts a Ray on this machine (loopback only, the
machine's cores, no dashboard), "auto" joins the cluster this machine belongs to, and
"ray://host:port" joins one through Ray Client. Ray is the `ray` package (the project's
optional extra `.[ray]`), imported only here and only when asked for, so that the local
process pool, the default, never loads it.

`run_seeds_on_ray` runs each seed's study (`bench.experiment.SeedStudy.run`) as a Ray task;
inside it, the study's map over a batch (`RayMap`) submits each simulation as a task of its
own and gathers the results in order. A task blocked on its simulations gives its CPU back
to Ray while it waits (Ray's rule for `ray.get` inside a task), so seeds and simulations
share the cluster's cores. The figures are the local run's for the same seeds: each study
draws from its own seeded generators, and a map's results come back in the order of its
jobs whatever node ran them. A progress bar counts simulations finished across the cluster
(each `RayMap` reports them to one `Progress` actor, which the driver polls).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from app.learning.blas import single_threaded_blas
from app.learning.jobs import SimulatedTrial

if TYPE_CHECKING:
    from bench.experiment import SeedOutcome, SeedStudy

LOCAL = "local"
POLL_S = 0.5  # how often the driver reads the progress actor


@contextmanager
def ray_session(address: str) -> Iterator[int]:
    """Ray started ("local") or joined ("auto", "ray://host:port") for the block; yields the
    cluster's CPUs. A local Ray binds loopback only and is shut down after the block."""
    import ray

    if address == LOCAL:
        ray.init(
            num_cpus=os.cpu_count() or 1,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            log_to_driver=False,
        )
    else:
        ray.init(address=address, log_to_driver=False)
    try:
        yield int(ray.cluster_resources().get("CPU", 1))
    finally:
        ray.shutdown()


def _remote_simulate(fn: Callable[..., SimulatedTrial]) -> Any:
    import ray

    @ray.remote(num_cpus=1)
    def simulate(*args: Any) -> SimulatedTrial:
        single_threaded_blas()
        return fn(*args)

    return simulate


class RayMap:
    """A `MapFn` whose jobs run as Ray tasks: map(fn, *iterables) submits fn(*args) for each
    job and returns the results in the jobs' order, reporting them to `progress`."""

    def __init__(self, progress: Any) -> None:
        self.progress = progress
        self._remote: dict[Callable[..., SimulatedTrial], Any] = {}

    def __call__(
        self, fn: Callable[..., SimulatedTrial], *iterables: Iterable[Any]
    ) -> list[SimulatedTrial]:
        import ray

        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = _remote_simulate(fn)
        refs = [remote.remote(*args) for args in zip(*iterables, strict=True)]
        results: list[SimulatedTrial] = ray.get(refs)
        self.progress.add.remote(len(results))
        return results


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
