"""The paper's study protocol, one step at a time: a compatibility module (issue 3,
"headless loop"; split in issue 14).

The names below now live in modules of one job each; import them from there. This module
re-exports them so `from app.learning.loop import X` and `loop.X` keep working:

- `protocol`: `ParameterSpace`, `ProtocolConfig`, `SCORE_MODELS`;
- `jobs`: trial jobs (`TrialJob`, `PolicyCallable`, `policy_callable`, `plan_batch`) and the
  simulator's interface (`Simulate`, `SimulatedTrial`, `MapFn`);
- `answers`: the raters' answers (`Score`, `Preference`, `PREFERENCE_CHOICES`) and
  `to_feedback`;
- `query_choice`: `QueryChoice`, `choose_queries`;
- `refit`: `RefitResult`, `fit_reward`, `reward_data`, `fit_reward_model`, `refit`;
- `policy_update`: `SampleScorer`;
- `study`: the headless study (`HandoverStudy`, `EvaluationConfig`, `BatchRecord`,
  `study_seed_sequence`, `study_records_as_dicts`).
"""

from __future__ import annotations

from app.learning.answers import PREFERENCE_CHOICES, Preference, Score, to_feedback
from app.learning.jobs import (
    MapFn,
    PolicyCallable,
    Simulate,
    SimulatedTrial,
    TrialJob,
    plan_batch,
    policy_callable,
)
from app.learning.policy_update import SampleScorer
from app.learning.protocol import SCORE_MODELS, FloatArray, ParameterSpace, ProtocolConfig
from app.learning.query_choice import QueryChoice, choose_queries
from app.learning.refit import (
    RefitResult,
    fit_reward,
    fit_reward_model,
    refit,
    reward_data,
)
from app.learning.study import (
    BatchRecord,
    EvaluationConfig,
    HandoverStudy,
    study_records_as_dicts,
    study_seed_sequence,
)

__all__ = [
    "PREFERENCE_CHOICES",
    "SCORE_MODELS",
    "BatchRecord",
    "EvaluationConfig",
    "FloatArray",
    "HandoverStudy",
    "MapFn",
    "ParameterSpace",
    "PolicyCallable",
    "Preference",
    "ProtocolConfig",
    "QueryChoice",
    "RefitResult",
    "SampleScorer",
    "Score",
    "Simulate",
    "SimulatedTrial",
    "TrialJob",
    "choose_queries",
    "fit_reward",
    "fit_reward_model",
    "plan_batch",
    "policy_callable",
    "refit",
    "reward_data",
    "study_records_as_dicts",
    "study_seed_sequence",
    "to_feedback",
]
