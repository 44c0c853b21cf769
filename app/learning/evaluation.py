"""The headless study's fixed evaluation set (`EvaluationConfig`): the contexts and seeds
every policy of a study is evaluated on (app.learning.study.HandoverStudy.evaluate)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from app.learning.contexts import AUTHORS, ContextPreset

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EvaluationConfig:
    """Fixed evaluation set: each context × each seed (the same for every study seed, so
    curves of different seeds are paired), static and dynamic contexts (the `authors`
    preset's by default, `for_preset` for another), and the two contexts of the policy-mean
    report.

    The policy MEAN is evaluated on every (context, seed). With `explore` the policy WITH
    its exploration noise is evaluated too, on the same (context, seed) pairs with one fixed
    z (d,) each (`exploration_z`, the same z at every evaluation: common random numbers):
    that is the expected utility of newly drawn trials, the quantity of the authors' curve
    (docs/sources.md: "the mean latent reward of newly drawn trials").
    """

    static_contexts_m_per_s: tuple[float, ...] = AUTHORS.eval_static_m_per_s
    dynamic_contexts_m_per_s: tuple[float, ...] = AUTHORS.eval_dynamic_m_per_s
    seeds: tuple[int, ...] = (910_001, 910_002, 910_003)
    report_static_m_per_s: float = AUTHORS.report_static_m_per_s
    report_dynamic_m_per_s: float = AUTHORS.report_dynamic_m_per_s
    explore: bool = True

    @classmethod
    def for_preset(cls, preset: ContextPreset, **fields: Any) -> EvaluationConfig:
        """The evaluation at `preset`'s contexts (other fields as given)."""
        return cls(
            static_contexts_m_per_s=preset.eval_static_m_per_s,
            dynamic_contexts_m_per_s=preset.eval_dynamic_m_per_s,
            report_static_m_per_s=preset.report_static_m_per_s,
            report_dynamic_m_per_s=preset.report_dynamic_m_per_s,
            **fields,
        )

    def exploration_z(self, n_params: int) -> FloatArray:
        """(n_jobs, d) fixed standard normals, one row per evaluation job."""
        rng = np.random.default_rng(np.random.SeedSequence([0xE7A1, *self.seeds]))
        return rng.standard_normal((len(self.jobs()), n_params))

    def jobs(self) -> list[tuple[float, int, bool]]:
        """(context, seed, dynamic) of every evaluation trial, static ones first."""
        out = [(c, s, False) for c in self.static_contexts_m_per_s for s in self.seeds]
        return out + [(c, s, True) for c in self.dynamic_contexts_m_per_s for s in self.seeds]
