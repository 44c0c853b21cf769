"""What the raters said, on n trials: the feedback the latent reward is learned from.

`Feedback` holds, as indices into the rows of the trial inputs X (n, D):

- preferences i ≻ j (preferred[i] judged better than other[i], (m,) each);
- "equal" answers (ours, not in the paper; the answer is kept, not dropped): tie_a, tie_b
  (t,) each;
- scores y_k (score_index (q,), score_value (q,)), raw 1-10 by default or on any other
  range, with who gave each (score_rater (q,), or one rater).

"Can't tell" answers carry no information and are not feedback at all.

The 1-10 scale as ordinal levels (`score_levels`: 1..10, halves rounded up) and the
ordinal score model's cutpoints b (9,): level l when the noisy latent reward lies in
(b_{l−1}, b_l], by default half-way between the levels (`DEFAULT_CUTPOINTS`), or learned
on the evidence in the unconstrained parametrisation b_1 = β_1, b_k = b_{k−1} + e^{β_k}
(`cutpoints_from_params`, its inverse `cutpoint_params`, and the Jacobian ∂b/∂β).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
SCORE_MIN, SCORE_MAX = 1.0, 10.0
N_SCORE_LEVELS = 10
# Ordinal model: score k when the noisy latent reward lies in (b_{k-1}, b_k]; by default the
# cutpoints sit halfway between the levels, so both score models start on the same scale.
DEFAULT_CUTPOINTS: Array = np.arange(1, N_SCORE_LEVELS, dtype=np.float64) + 0.5


@dataclass(frozen=True)
class Feedback:
    """Feedback on n points, as indices into the rows of X.

    preferred / other (m,): preferred[i] was judged better than other[i];
    tie_a / tie_b (t,): judged equal; score_index (q,) with score_value (q,) in [1, 10].
    score_rater (q,), preference_rater (m,), tie_rater (t,): who gave each answer, raters
    numbered 0, 1, ... with every rater who scored before any who only compared (None: one
    rater, 0). The per-rater score offsets are over the raters who scored (`n_raters`); a
    per-rater noise scale, over every rater (`n_answering_raters`).
    """

    n_points: int
    preferred: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    other: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tie_a: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tie_b: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    score_index: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    score_value: Array = field(default_factory=lambda: np.zeros(0))
    score_rater: IntArray | None = None  # (q,) who gave each score; None: one rater
    preference_rater: IntArray | None = None  # (m,) who gave each preference
    tie_rater: IntArray | None = None  # (t,) who gave each "equal" answer
    # The scale absolute feedback lives on: people's 1-10 scores, or any other range (the
    # toy task scores its raw reward, −12 .. 0).
    score_range: tuple[float, float] = (SCORE_MIN, SCORE_MAX)

    def __post_init__(self) -> None:
        for name, answers in (
            ("score_rater", "score_index"),
            ("preference_rater", "preferred"),
            ("tie_rater", "tie_a"),
        ):
            count = len(np.asarray(getattr(self, answers)).reshape(-1))
            given = getattr(self, name)
            raters = np.zeros(count, dtype=np.int64) if given is None else np.asarray(given)
            if raters.size and (not np.issubdtype(raters.dtype, np.integer) or raters.min() < 0):
                raise ValueError(f"{name} must hold non-negative integer rater numbers")
            raters = raters.astype(np.int64).reshape(-1)
            if len(raters) != count:
                raise ValueError(f"{name} and {answers} differ in length")
            object.__setattr__(self, name, raters)
        for name in ("preferred", "other", "tie_a", "tie_b", "score_index"):
            arr = np.asarray(getattr(self, name))
            if arr.size and not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"{name} must hold integer trial indices")
            arr = arr.astype(np.int64).reshape(-1)
            if np.any((arr < 0) | (arr >= self.n_points)):
                bad = arr[(arr < 0) | (arr >= self.n_points)][0]
                raise ValueError(
                    f"{name} refers to trial {bad}, but there are only {self.n_points} trials"
                )
            object.__setattr__(self, name, arr)
        values = np.asarray(self.score_value, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "score_value", values)
        for a, b, what in (("preferred", "other", "preference"), ("tie_a", "tie_b", "tie")):
            if len(getattr(self, a)) != len(getattr(self, b)):
                raise ValueError(f"{a} and {b} differ in length")
            same = getattr(self, a) == getattr(self, b)
            if np.any(same):
                raise ValueError(f"a {what} compares trial {getattr(self, a)[same][0]} with itself")
        if len(values) != len(self.score_index):
            raise ValueError("score_index and score_value differ in length")
        if not np.all(np.isfinite(values)):
            raise ValueError("scores must be finite")
        low, high = self.score_range
        outside = (values < low) | (values > high)
        if np.any(outside):
            raise ValueError(f"scores must lie in [{low:g}, {high:g}], got {values[outside][0]:g}")

    @property
    def n_terms(self) -> int:
        return len(self.preferred) + len(self.tie_a) + len(self.score_index)

    @property
    def n_raters(self) -> int:
        """The raters who scored (the per-rater offsets' count)."""
        raters = np.asarray(self.score_rater)
        return int(raters.max()) + 1 if raters.size else 0

    @property
    def n_answering_raters(self) -> int:
        """Every rater with an answer here (the per-rater noise scales' count)."""
        every = np.concatenate(
            [
                np.asarray(self.score_rater),
                np.asarray(self.preference_rater),
                np.asarray(self.tie_rater),
            ]
        )
        return int(every.max()) + 1 if every.size else 0


def score_levels(values: Array) -> IntArray:
    """Scores as ordinal levels 1..10, halves rounded up (6.5 -> 7, 9.5 -> 10)."""
    return np.floor(np.asarray(values, dtype=np.float64) + 0.5).astype(np.int64)


def cutpoints_from_params(params: Array) -> Array:
    """Ordered cutpoints b (9,) from unconstrained β (9,): b_1 = β_1, b_k = b_{k−1} + e^{β_k}.

    Any β gives strictly increasing cutpoints, so an optimiser over β needs no constraint.
    """
    beta = np.asarray(params, dtype=np.float64).reshape(-1)
    if len(beta) != N_SCORE_LEVELS - 1 or not np.all(np.isfinite(beta)):
        raise ValueError(f"cutpoint parameters must be {N_SCORE_LEVELS - 1} finite values")
    return np.asarray(beta[0] + np.concatenate([[0.0], np.cumsum(np.exp(beta[1:]))]))


def cutpoint_params(cutpoints: Array) -> Array:
    """The inverse of :func:`cutpoints_from_params`: β = (b_1, log(b_2 − b_1), ...)."""
    b = np.asarray(cutpoints, dtype=np.float64).reshape(-1)
    if len(b) != N_SCORE_LEVELS - 1 or not np.all(np.diff(b) > 0):
        raise ValueError(f"cutpoints must be {N_SCORE_LEVELS - 1} increasing values")
    return np.concatenate([[b[0]], np.log(np.diff(b))])


def _cutpoint_jacobian(params: Array) -> Array:
    """∂b_k/∂β_j (9, 9): 1 in column 0, e^{β_j} for k ≥ j ≥ 1, 0 above the diagonal."""
    m = N_SCORE_LEVELS - 1
    jac = np.tril(np.ones((m, m))) * np.concatenate([[1.0], np.exp(params[1:])])[None, :]
    jac[:, 0] = 1.0
    return jac
