"""The session export format, shared by the JSON export, the CSV export and the import:
its name, the columns of its trial, policy-version and reward-fit rows, and the error an
import raises for a file that is not such an export."""

from __future__ import annotations

FORMAT = "handover-lab-session/1"

TRIAL_FIELDS = (
    "id",
    "index_in_session",
    "batch_index",
    "policy_version_id",
    "state",
    "seed",
    "context_true_m_per_s",
    "context_estimated_m_per_s",
    "policy_noise",
    "params",
    "metrics",
    "error",
    "attempts",
    "created_at",
    "started_at",
    "finished_at",
)
POLICY_FIELDS = (
    "id",
    "version",
    "mean_offset",
    "gains",
    "covariance",
    "reward_fit_id",
    "update_report",
    "created_at",
)
FIT_FIELDS = (
    "id",
    "hyperparameters",
    "log_evidence",
    "feedback_rows",
    "n_trials",
    "seconds",
    "trigger",
    "created_at",
)


class ExportFormatError(ValueError):
    """An import file that cannot be read as a session export; the message says why."""
