"""What a trial worker runs: simulate one queued trial, or build an A|B replay, and send
the files back as bytes.

This is the only place the server touches the simulator. It runs in the trial pool (a
local process pool, or Ray tasks on a cluster: `app.services.process_pools`,
`app.services.ray_pool`), never on the event loop: PyBullet holds the GIL. Everything the
worker needs comes in a picklable `SimulationJob`; everything it produces goes back as a
`TrialOutput` of plain Python values and bytes, so no numpy array or ORM object crosses the
boundary, and no worker needs the server's disk: the server writes the files under its
data root (`app.services.trial_files`).
What the worker prints goes to stderr (the server's terminal), not stdout; PyBullet's
`argv[0]=` connect banner, once per trial, is dropped in `sim.world.connect`.

Policy (Kupcsik, Hsu, Lee 2015, Sec. 3.2): the robot acts on its ESTIMATED context ŝ, so the
trial gets a callable ŝ ↦ ω = clip(a + K ŝ + L z, box), with L the Cholesky factor of the
policy covariance and z (d,) the standard normals stored with the trial when its batch was
planned (`app.learning.jobs.policy_callable`). (context, seed, a, K, L, z) reproduce the
trial exactly.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from app.learning.jobs import PolicyCallable
from sim.world import stdout_to_stderr


class InfrastructureError(RuntimeError):
    """The worker could not do its job for reasons outside the trial (disk, pool, import).

    Such trials are retried a bounded number of times; an error the simulation itself raises
    (bad parameters, a bug) fails the trial at once.
    """


@dataclass(frozen=True)
class SimulationJob:
    """A worker's job: simulate one stored trial (its id, the true speed in m/s, the seed, the
    policy sample). The learning package's `app.learning.jobs.TrialJob` is what the headless
    study plans; this is what a pool runs."""

    trial_id: int
    context_true_m_per_s: float
    seed: int
    policy: PolicyCallable


@dataclass(frozen=True)
class TrialFiles:
    """A trial's files as bytes: the trajectory (`sim.trajectory`: `.npz` arrays and `.json`
    sidecar) and its replay (`sim.replay`, a `.viser` recording)."""

    trajectory_npz: bytes
    trajectory_json: bytes
    replay_viser: bytes


@dataclass(frozen=True)
class TrialOutput:
    """What a finished simulation reports back (plain values, JSON-ready, and the files)."""

    trial_id: int
    params: list[float] | None
    context_estimated_m_per_s: float | None
    metrics: dict[str, Any]
    files: TrialFiles
    worker_s: float
    """Seconds the job took inside its worker (simulation, replay, bytes), as its worker's
    clock measured them: the server's time from submit to result less this is what the
    pool (a process pool's pipes, or Ray) added (`handover bench scale`)."""


def run_job(job: SimulationJob) -> TrialOutput:
    """Simulate `job`; its trajectory and replay come back as bytes."""
    start = time.perf_counter()
    from sim import replay
    from sim.trial import run_trial

    with stdout_to_stderr():
        result = run_trial(job.context_true_m_per_s, job.policy, job.seed)
        files = TrialFiles(
            trajectory_npz=result.trajectory.npz_bytes(),
            trajectory_json=result.trajectory.sidecar_bytes(),
            replay_viser=replay.single_replay(result.trajectory),
        )
    estimated = result.context_estimated_m_per_s
    return TrialOutput(
        trial_id=job.trial_id,
        params=None if result.params is None else [float(v) for v in result.params.as_array()],
        context_estimated_m_per_s=(
            None if estimated is None or not math.isfinite(estimated) else float(estimated)
        ),
        metrics=result.metrics.as_dict(),
        files=files,
        worker_s=time.perf_counter() - start,
    )


def pair_replay(a: tuple[bytes, bytes], b: tuple[bytes, bytes]) -> bytes:
    """The A|B replay (`sim.replay.pair_replay`) of two trajectories, each given as its
    (`.npz`, `.json`) bytes."""
    from sim import replay, trajectory

    with stdout_to_stderr():
        return replay.pair_replay(trajectory.from_bytes(*a), trajectory.from_bytes(*b))
