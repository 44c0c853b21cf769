"""The toy cannon task, exactly as the authors ran it (docs/sources.md).

Kupcsik, Hsu, Lee (ISRR 2015) test their reward learning first on a 1-D contextual task: a
cannon at x = 0 fires over hilly terrain at a target distance s (the context). The policy
chooses the launch angle; the reward is minus the distance between where the ball lands and
the target point on the terrain. Every number here is the authors' (docs/sources.md), and each
function's docstring names the item of that specification it implements:

- *terrain*: y(x) = Σ_i h_i exp(−(x − c_i)² / w_i) on x ∈ [0, 12], grid step 0.01
  (1201 points); note the division by w_i, not by 2 w_i².
- *action*: θ = ω + N(0, (1°)²), clipped to [1°, 89°]; speed v = 1;
  y_p(x) = x tanθ − 0.0981 x² / (2 v² cos²θ).
- *landing*: the first grid point after x = 0 where y_p < y.
- *reward*: r = −‖(x_land, y(x_land)) − (s, y(s))‖; the authors' code adds 4
  (`AUTHORS_REWARD_OFFSET`), their plots subtract it again. Everything here returns the raw r.
- *policy*: π(ω | s) = N(a + A s, σ²), starting at a = π/4, A = 0, σ = 0.2.
- *schedule* and *evaluation*: see `ToyCannonSchedule`, `evaluate_authors`, `evaluate_dense`.

Lengths (x, s, y) are in the toy's own unit (it has no physical one); angles in radians.
Pure numpy; randomness only from an explicit `numpy.random.Generator`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

# --- terrain (spec: terrain) ---------------------------------------------------------------
TERRAIN_CENTERS: tuple[float, ...] = (3.0, 5.0, 6.0, 7.0)
TERRAIN_HEIGHTS: tuple[float, ...] = (0.3, 0.3, 0.4, 0.2)
TERRAIN_WIDTHS: tuple[float, ...] = (0.5, 0.5, 0.1, 2.0)
X_MIN = 0.0
X_MAX = 12.0
X_STEP = 0.01
N_X_GRID = 1201

# --- action (spec: action) -----------------------------------------------------------------
LAUNCH_SPEED = 1.0
GRAVITY = 0.0981
ANGLE_NOISE_STD_RAD = math.pi / 180.0
ANGLE_MIN_RAD = math.pi / 180.0
ANGLE_MAX_RAD = 89.0 * math.pi / 180.0

# --- reward (spec: reward) -----------------------------------------------------------------
AUTHORS_REWARD_OFFSET = 4.0  # the authors' code reports r + 4; nothing here adds it

# --- policy (spec: policy) -----------------------------------------------------------------
INITIAL_A_RAD = math.pi / 4.0
INITIAL_A_SLOPE_RAD_PER_UNIT = 0.0
INITIAL_SIGMA_RAD = 0.2

DEFAULT_QUADRATURE_NODES = 21
_CHUNK_SHOTS = 2048  # shots per block in the landing search: bounds memory to ~20 MB


def terrain_height(x: npt.ArrayLike) -> FloatArray:
    """Terrain height y(x) = Σ_i h_i exp(−(x − c_i)² / w_i) (spec: terrain).

    x: any shape; returns the same shape. Defined for every real x (the task uses [0, 12]).
    """
    x_arr = np.asarray(x, dtype=np.float64)
    y = np.zeros_like(x_arr)
    for c, h, w in zip(TERRAIN_CENTERS, TERRAIN_HEIGHTS, TERRAIN_WIDTHS, strict=True):
        y = y + h * np.exp(-((x_arr - c) ** 2) / w)
    return y


def _make_x_grid() -> FloatArray:
    grid = np.round(X_MIN + X_STEP * np.arange(N_X_GRID, dtype=np.float64), 10)
    grid.setflags(write=False)
    return grid


X_GRID: FloatArray = _make_x_grid()
"""(1201,) the authors' grid x = 0, 0.01, ..., 12 (spec: terrain). Read-only."""

TERRAIN_GRID: FloatArray = terrain_height(X_GRID)
"""(1201,) y(x) on `X_GRID` (spec: terrain). Read-only."""
TERRAIN_GRID.setflags(write=False)


def clip_angle(angle_rad: npt.ArrayLike) -> FloatArray:
    """Clip launch angles to [1°, 89°] (spec: action, the clip after the noise).

    angle_rad: any shape; returns the same shape, in radians.
    """
    return np.clip(np.asarray(angle_rad, dtype=np.float64), ANGLE_MIN_RAD, ANGLE_MAX_RAD)


def projectile_height(
    x: npt.ArrayLike, angle_rad: npt.ArrayLike, speed: float = LAUNCH_SPEED
) -> FloatArray:
    """Ball height y_p(x) = x tanθ − 0.0981 x² / (2 v² cos²θ) (spec: action).

    x and angle_rad broadcast together (e.g. x (n_x,) with angle_rad (n_shots, 1) gives
    (n_shots, n_x)). angle_rad is the final angle: noise and clipping are not applied here.
    """
    x_arr = np.asarray(x, dtype=np.float64)
    theta = np.asarray(angle_rad, dtype=np.float64)
    cos_theta = np.cos(theta)
    return x_arr * np.tan(theta) - GRAVITY * x_arr**2 / (2.0 * speed**2 * cos_theta**2)


def landing_index(angle_rad: npt.ArrayLike, speed: float = LAUNCH_SPEED) -> IndexArray:
    """Index into `X_GRID` where a ball fired at the final angle lands (spec: landing).

    The landing point is the first grid point after x = 0 (index >= 1) where y_p < y.
    Our choice where the notes are silent: a ball that never goes below the terrain on the
    grid lands at the last grid point, x = 12 (index 1200). At the task's speed v = 1 this
    never happens (the flat-ground range is at most v²/0.0981 ≈ 10.19); `speed` exists only
    to exercise that branch.

    angle_rad: any shape, the angle after noise and clipping; returns the same shape.
    """
    theta = np.asarray(angle_rad, dtype=np.float64)
    flat = theta.reshape(-1)
    out = np.empty(flat.shape, dtype=np.intp)
    x_after = X_GRID[1:]
    y_after = TERRAIN_GRID[1:]
    for start in range(0, flat.size, _CHUNK_SHOTS):
        block = flat[start : start + _CHUNK_SHOTS, None]
        below = projectile_height(x_after, block, speed) < y_after
        first = np.argmax(below, axis=1) + 1
        out[start : start + _CHUNK_SHOTS] = np.where(below.any(axis=1), first, N_X_GRID - 1)
    return out.reshape(theta.shape)


def landing_point(
    angle_rad: npt.ArrayLike, speed: float = LAUNCH_SPEED
) -> tuple[FloatArray, FloatArray]:
    """Landing point (x_land, y(x_land)) on the terrain grid (spec: landing).

    angle_rad: any shape, the final angle (after noise and clipping). Returns two arrays of
    that shape: x_land and the terrain height there.
    """
    idx = landing_index(angle_rad, speed)
    return X_GRID[idx], TERRAIN_GRID[idx]


def reward_deterministic(
    angle_rad: npt.ArrayLike, noise_rad: npt.ArrayLike, target_x: npt.ArrayLike
) -> FloatArray:
    """True reward for a given angle-noise sample (spec: action + landing + reward).

    θ = clip(angle_rad + noise_rad, 1°, 89°); r = −‖(x_land, y(x_land)) − (s, y(s))‖ with
    s = target_x. The authors' code reports r + 4 (`AUTHORS_REWARD_OFFSET`); this is raw r.

    angle_rad (ω), noise_rad and target_x broadcast together, e.g. all (n,) -> (n,).
    Pass noise_rad = 0 for the noise-free shot.
    """
    theta = clip_angle(np.asarray(angle_rad, dtype=np.float64) + np.asarray(noise_rad))
    s = np.asarray(target_x, dtype=np.float64)
    theta, s = np.broadcast_arrays(theta, s)
    x_land, y_land = landing_point(theta)
    return -np.hypot(x_land - s, y_land - terrain_height(s))


def reward(
    angle_rad: npt.ArrayLike, target_x: npt.ArrayLike, rng: np.random.Generator
) -> FloatArray:
    """True reward of one noisy shot per element, as in a trial (spec: action + reward).

    Draws θ = ω + N(0, (1°)²) per element from rng, then as `reward_deterministic`.
    angle_rad (ω) and target_x broadcast, e.g. (n,), (n,) -> (n,). Raw r (no +4).
    """
    omega, s = np.broadcast_arrays(
        np.asarray(angle_rad, dtype=np.float64), np.asarray(target_x, dtype=np.float64)
    )
    noise = rng.normal(0.0, ANGLE_NOISE_STD_RAD, size=omega.shape)
    return reward_deterministic(omega, noise, s)


def expected_reward(
    angle_rad: npt.ArrayLike,
    target_x: npt.ArrayLike,
    n_nodes: int = DEFAULT_QUADRATURE_NODES,
) -> FloatArray:
    """Reward with the angle noise averaged out: E_ε[r(clip(ω + ε), s)], ε ~ N(0, (1°)²).

    Spec: action + reward, the noise integrated by Gauss-Hermite quadrature with n_nodes
    nodes (ε_k = √2 σ z_k, weights w_k / √π). angle_rad (ω) and target_x broadcast,
    e.g. (n,), (n,) -> (n,). Raw r (no +4).

    r is a step function of the angle (the landing lives on the 0.01 grid and jumps over hill
    shadows), so the quadrature is approximate: where a jump falls inside the noise, 21 nodes
    are off by up to about 0.01 for that context; averages over many contexts are far better.
    """
    z, w = np.polynomial.hermite.hermgauss(n_nodes)
    noise = math.sqrt(2.0) * ANGLE_NOISE_STD_RAD * z
    omega, s = np.broadcast_arrays(
        np.asarray(angle_rad, dtype=np.float64), np.asarray(target_x, dtype=np.float64)
    )
    r = reward_deterministic(omega[..., None], noise, s[..., None])
    result: FloatArray = r @ (w / math.sqrt(math.pi))
    return result


def policy_mean_angle(a_rad: float, A_rad_per_unit: float, target_x: npt.ArrayLike) -> FloatArray:
    """Policy mean ω = a + A s (spec: policy). target_x: any shape; returns the same shape."""
    return a_rad + A_rad_per_unit * np.asarray(target_x, dtype=np.float64)


def sample_policy_angle(
    a_rad: float,
    A_rad_per_unit: float,
    sigma_rad: float,
    target_x: npt.ArrayLike,
    rng: np.random.Generator,
) -> FloatArray:
    """Draw ω ~ π(ω | s) = N(a + A s, σ²) (spec: policy). target_x (n,) -> (n,).

    This is the policy's exploration; the angle noise of the cannon comes on top of it in
    `reward`.
    """
    mean = policy_mean_angle(a_rad, A_rad_per_unit, target_x)
    return mean + sigma_rad * rng.standard_normal(size=mean.shape)


@dataclass(frozen=True)
class ToyCannonSchedule:
    """The authors' trial schedule and evaluation (spec: schedule, evaluation).

    40 initial trials with s ~ U[2, 10]; then 30 updates of 5 new trials each with
    s ~ N(5, 1.5) (variance 1.5, std √1.5, not clipped): 190 evaluations; 15 seeds.
    Evaluation on 30 contexts drawn once from U[2, 10].
    """

    n_initial_trials: int = 40
    n_updates: int = 30
    per_update: int = 5
    initial_context_low: float = 2.0
    initial_context_high: float = 10.0
    update_context_mean: float = 5.0
    update_context_var: float = 1.5
    n_eval: int = 30
    eval_context_low: float = 2.0
    eval_context_high: float = 10.0
    n_seeds: int = 15

    @property
    def n_evaluations(self) -> int:
        """Total trials: n_initial_trials + n_updates · per_update (190)."""
        return self.n_initial_trials + self.n_updates * self.per_update

    def initial_contexts(self, rng: np.random.Generator) -> FloatArray:
        """(n_initial_trials,) contexts s ~ U[initial_context_low, initial_context_high]."""
        return rng.uniform(
            self.initial_context_low, self.initial_context_high, self.n_initial_trials
        )

    def update_contexts(self, rng: np.random.Generator) -> FloatArray:
        """(per_update,) contexts s ~ N(mean, var) for one update, not clipped."""
        std = math.sqrt(self.update_context_var)
        return rng.normal(self.update_context_mean, std, size=self.per_update)

    def eval_contexts(self, seed: int) -> FloatArray:
        """(n_eval,) the fixed evaluation contexts drawn from `seed` (spec: evaluation)."""
        return draw_eval_contexts(seed, self.n_eval, self.eval_context_low, self.eval_context_high)


def draw_eval_contexts(
    seed: int, n_eval: int = 30, low: float = 2.0, high: float = 10.0
) -> FloatArray:
    """(n_eval,) evaluation contexts s ~ U[low, high] from a fresh generator seeded with seed.

    Spec: evaluation ("30 fixed contexts from U[2, 10]"). Same seed, same contexts.
    """
    return np.random.default_rng(seed).uniform(low, high, n_eval)


def evaluate_authors(
    a_rad: float, A_rad_per_unit: float, contexts: npt.ArrayLike, rng: np.random.Generator
) -> float:
    """Mean reward of the policy mean over fixed contexts, as the authors' code measures it.

    Spec: evaluation. The policy mean ω = a + A s (no exploration), one noisy shot per
    context (the cannon's 1° angle noise still applies). contexts: (n_eval,). Raw r (no +4).
    """
    s = np.asarray(contexts, dtype=np.float64)
    return float(np.mean(reward(policy_mean_angle(a_rad, A_rad_per_unit, s), s, rng)))


def evaluate_dense(
    a_rad: float,
    A_rad_per_unit: float,
    n_grid: int = 801,
    n_nodes: int = DEFAULT_QUADRATURE_NODES,
    low: float = 2.0,
    high: float = 10.0,
) -> float:
    """Noise-free figure of a linear policy: mean of `expected_reward` of ω = a + A s.

    Spec: evaluation, with the contexts replaced by a dense uniform grid of n_grid points on
    [low, high] and the angle noise integrated out, so the number carries no sampling noise.
    """
    s = np.linspace(low, high, n_grid)
    omega = policy_mean_angle(a_rad, A_rad_per_unit, s)
    return float(np.mean(expected_reward(omega, s, n_nodes)))
