"""Run one queued trial in a worker process: simulate, write trajectory and replay, report.

This is the only place the server touches the simulator. It runs inside the trial process
pool (`app.services.workers`), never on the event loop: PyBullet holds the GIL. Everything
the worker needs comes in a picklable `SimulationJob`; everything it produces goes back as a
`TrialOutput` of plain Python values, so no numpy array or ORM object crosses the boundary.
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
from dataclasses import dataclass
from pathlib import Path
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
    policy sample) and write its files into a folder. The learning package's
    `app.learning.jobs.TrialJob` is what the headless study plans; this is what a pool runs."""

    trial_id: int
    context_true_m_per_s: float
    seed: int
    policy: PolicyCallable
    out_dir: str


@dataclass(frozen=True)
class TrialOutput:
    """What a finished simulation reports back (plain values, JSON-ready)."""

    trial_id: int
    params: list[float] | None
    context_estimated_m_per_s: float | None
    metrics: dict[str, Any]
    trajectory_path: str
    replay_path: str


def run_job(job: SimulationJob) -> TrialOutput:
    """Simulate `job`, write `trajectory.npz/.json` and `replay.viser` into job.out_dir."""
    from sim import replay
    from sim.trial import run_trial

    out = Path(job.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InfrastructureError(f"cannot create the trial folder {out}: {exc}") from exc
    with stdout_to_stderr():
        result = run_trial(job.context_true_m_per_s, job.policy, job.seed)
        try:
            npz_path, _ = result.trajectory.save(out)
            replay_path = replay.write_replay(
                replay.single_replay(result.trajectory), out / "replay.viser"
            )
        except OSError as exc:
            raise InfrastructureError(f"cannot write the trial's files: {exc}") from exc
    estimated = result.context_estimated_m_per_s
    return TrialOutput(
        trial_id=job.trial_id,
        params=None if result.params is None else [float(v) for v in result.params.as_array()],
        context_estimated_m_per_s=(
            None if estimated is None or not math.isfinite(estimated) else float(estimated)
        ),
        metrics=result.metrics.as_dict(),
        trajectory_path=str(npz_path),
        replay_path=str(replay_path),
    )
