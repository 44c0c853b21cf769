"""The headless study run through the server (`handover experiment --through-server`).

What is measured is what ships: each seed runs the protocol in a real `handover serve` on
loopback (bench.live_server.LiveServer: uvicorn, the orchestrator's process pool and
refits, a SQLite file in a temporary folder), not in `HandoverStudy`. One session is
configured as the study is; its synthetic rater answers every open item through the admin
route `POST /api/sessions/{id}/synthetic-rater`, which asks `/next`'s item choice and stores
each answer with the feedback functions people's answers go through. When the session has
finished, its export (`GET /api/sessions/{id}/export`, what a researcher downloads) gives
every policy version, trial and answer; each policy version that drew trials is evaluated
exactly as the headless study evaluates its policies (`HandoverStudy.evaluate`: the same
evaluation trials, rater and simulator), and the records are summarised into the same
table. A server of its own process rather than an app in this one (ours): benchmarks drive
the server over HTTP, never its internals (docs/architecture.md#boundaries).

Both runs draw every random number from the same keys (app.learning.streams), so for the
same seed and config they make the same trials, answers and policies; what could differ is
floating-point rounding (the server stores ω, metrics, hyperparameters and policies as JSON,
which keeps every float exactly, and sums the same terms in the same order: no difference
in our runs). The model's latent reward of the evaluation trials is not measured here (the
server keeps no fit object), and the server's last refit after the final batch, whose policy
draws no trial, is not evaluated.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.learning import raters
from app.learning.blas import single_threaded_blas
from app.learning.creps import LinearGaussianPolicy
from app.learning.evaluation import EvaluationConfig
from app.learning.protocol import ProtocolConfig
from app.learning.study import HandoverStudy
from app.learning.study_record import BatchRecord, study_records_as_dicts
from bench.experiment import parameter_space, simulate_trial, study_result, worker_map
from bench.live_server import ADMIN, LiveServer

# The synthetic rater's run seed: 0 answers as the headless study's rater does.
RATER_SEED = 0
POLL_S = 0.1
# What a session's config sets, as ProtocolConfig fields (app/services/protocol.py maps a
# session's config back to these); every other field must keep its default.
SESSION_SETS = (
    "n_initial_trials",
    "batch_size",
    "kl_bound",
    "score_model",
    "reward_hyperparameters",
    "reward_lengthscale",
    "reward_signal_std",
    "query_strategy",
    "rater_noise",
    "dynamic_fraction",
    "static_context_m_per_s",
    "dynamic_context_m_per_s",
)


def session_config_for(config: ProtocolConfig, trials: int, seed: int) -> dict[str, Any]:
    """The session config (JSON) that runs `config` for `trials` trials; ValueError naming
    what a session cannot be configured with (the headless study's other settings)."""
    extra = (trials - config.n_initial_trials) % config.batch_size
    if trials < config.n_initial_trials or extra:
        raise ValueError(
            f"--through-server needs --trials = {config.n_initial_trials} + a multiple of "
            f"{config.batch_size} (the server's last batch stops at max_trials, the headless "
            f"study's does not), got {trials}"
        )
    defaults = ProtocolConfig()
    differ = [
        f.name
        for f in dataclasses.fields(config)
        if f.name not in SESSION_SETS and getattr(config, f.name) != getattr(defaults, f.name)
    ]
    if differ:
        raise ValueError(
            "--through-server runs what a session can be configured with; a session cannot "
            f"set {', '.join(differ)} (leave them at their defaults)"
        )
    return {
        "n_initial_trials": config.n_initial_trials,
        "batch_size": config.batch_size,
        "max_trials": trials,
        "kl_bound": config.kl_bound,
        "score_model": config.score_model,
        "reward_hyperparameters": config.reward_hyperparameters,
        "reward_lengthscale": config.reward_lengthscale,
        "reward_signal_std": config.reward_signal_std,
        "query_strategy": config.query_strategy,
        "rater_noise": config.rater_noise,
        "ask_scores": True,
        "raters_per_trial": 1,
        "overlap": False,
        "watch_gate": False,
        "seed": seed,
        "contexts": {
            "dynamic_fraction": config.dynamic_fraction,
            "static_low_m_per_s": config.static_context_m_per_s[0],
            "static_high_m_per_s": config.static_context_m_per_s[1],
            "dynamic_low_m_per_s": config.dynamic_context_m_per_s[0],
            "dynamic_high_m_per_s": config.dynamic_context_m_per_s[1],
        },
    }


def run_session(
    session_config: dict[str, Any], root: Path, *, workers: int, progress: Any = None
) -> dict[str, Any]:
    """Run one session to its end in a real server under `root`; its synthetic rater
    answers every item. Returns the session's export."""
    server = LiveServer(root, workers=workers)
    server.start()
    try:
        with httpx.Client(base_url=server.url, headers=ADMIN, timeout=600) as http:
            body = {"name": "through-server", "config": session_config}
            created = http.post("/api/sessions", json=body)
            if created.status_code != 201:
                raise RuntimeError(f"the server refused the session: {created.text}")
            sid = created.json()["id"]
            seen = 0
            while True:
                status = http.get(f"/api/sessions/{sid}").json()
                if status.get("last_refit_error"):
                    raise RuntimeError(f"a refit failed: {status['last_refit_error']}")
                version = int(status["progress"]["policy_version"])
                if progress is not None and version > seen:
                    progress.update(version - seen)
                    seen = version
                if status["state"] == "finished" and not status["progress"]["refitting"]:
                    exported: dict[str, Any] = http.get(f"/api/sessions/{sid}/export").json()
                    return exported
                run = http.post(f"/api/sessions/{sid}/synthetic-rater", json={"seed": RATER_SEED})
                if run.status_code != 200:
                    raise RuntimeError(f"the synthetic rater was refused: {run.text}")
                if run.json()["answers"] == 0:
                    time.sleep(POLL_S)
    finally:
        server.stop()


def session_records(
    exported: dict[str, Any], config: ProtocolConfig, trials: int, evaluator: HandoverStudy
) -> list[BatchRecord]:
    """One record per policy version that drew trials, as `HandoverStudy` records them:
    the version's evaluation (by `evaluator`), its batch's success and feedback, and the
    update that made it; from the session's export."""
    n_records = 1 + (trials - config.n_initial_trials) // config.batch_size
    rows = exported["trials"]
    batch_of = {t["id"]: t["batch_index"] for t in rows}
    scored = [batch_of[s["trial_id"]] for s in exported["scores"] if not s["withdrawn_at"]]
    compared = [
        (batch_of[p["trial_b_id"]], p["choice"])
        for p in exported["preferences"]
        if not p["withdrawn_at"]
    ]
    fit_seconds = {f["id"]: f["seconds"] for f in exported["reward_fits"]}
    versions = sorted(exported["policy_versions"], key=lambda v: v["version"])[:n_records]
    if len(versions) < n_records:
        raise RuntimeError(f"the session made {len(versions)} policy versions, not {n_records}")
    report_static = evaluator.evaluation.report_static_m_per_s
    report_dynamic = evaluator.evaluation.report_dynamic_m_per_s
    records = []
    for version in versions:
        k = version["version"]
        report = version["update_report"] or {}
        evaluator.policy = LinearGaussianPolicy(
            a=np.asarray(version["mean_offset"], dtype=np.float64),
            K=np.asarray(version["gains"], dtype=np.float64),
            Sigma=np.asarray(version["covariance"], dtype=np.float64),
        )
        figures: dict[str, Any] = dict(evaluator.evaluate())
        for key in ("latent_reward", "latent_reward_static", "latent_reward_dynamic"):
            figures[key] = math.nan  # the server keeps no fit object to predict with
        batch = [t for t in rows if t["batch_index"] == k]
        records.append(
            BatchRecord(
                trials=config.n_initial_trials + k * config.batch_size,
                batch_success_rate=float(
                    np.mean([bool((t["metrics"] or {}).get("success")) for t in batch])
                ),
                n_preferences=sum(
                    1 for b, c in compared if b == k and c not in ("equal", "cant_tell")
                ),
                n_ties=sum(1 for b, c in compared if b == k and c == "equal"),
                n_scores=sum(1 for b in scored if b == k),
                policy_mean_static=[float(v) for v in evaluator.policy_mean(report_static)],
                policy_mean_dynamic=[float(v) for v in evaluator.policy_mean(report_dynamic)],
                kl=None if k == 0 else report.get("kl"),
                ess=None if k == 0 else report.get("ess"),
                update_success=None if k == 0 else bool(report.get("success")),
                reason="" if k == 0 else str(report.get("reason", "")),
                refit_seconds=float(fit_seconds.get(version["reward_fit_id"]) or 0.0),
                **figures,
            )
        )
    return records


def run_through_server(
    trials: int = 150,
    seeds: int = 5,
    *,
    workers: int = 2,
    config: ProtocolConfig | None = None,
    evaluation: EvaluationConfig | None = None,
    progress: bool = True,
    first_seed: int = 0,
) -> dict[str, Any]:
    """`bench.experiment.run_benchmark`'s study, each seed run through the server; the same
    JSON-able figures (keys as there, with "through_server": True)."""
    from tqdm import tqdm

    cfg = (config or ProtocolConfig()).validate()
    if seeds < 1 or workers < 1 or first_seed < 0:
        raise ValueError(
            f"need seeds >= 1, workers >= 1, first_seed >= 0; got {seeds}, {workers}, {first_seed}"
        )
    study_seeds = list(range(first_seed, first_seed + seeds))
    session_configs = [session_config_for(cfg, trials, seed) for seed in study_seeds]
    ev = evaluation or EvaluationConfig()
    space = parameter_space()
    rater = raters.SyntheticRater()
    single_threaded_blas()
    n_records = 1 + (trials - cfg.n_initial_trials) // cfg.batch_size
    per_seed: list[list[dict[str, Any]]] = []
    with tqdm(
        total=seeds * n_records, unit="policy", disable=not progress, desc="through server"
    ) as bar:
        for seed, session_config in zip(study_seeds, session_configs, strict=True):
            with tempfile.TemporaryDirectory(prefix="handover-through-server-") as tmp:
                exported = run_session(session_config, Path(tmp), workers=workers, progress=bar)
                with worker_map(workers) as map_fn:
                    evaluator = HandoverStudy(
                        space,
                        simulate_trial,
                        seed=seed,
                        rater=rater,
                        config=cfg,
                        evaluation=ev,
                        map_fn=map_fn,
                    )
                    records = session_records(exported, cfg, trials, evaluator)
            per_seed.append(study_records_as_dicts(records))
    return study_result(
        per_seed,
        space,
        cfg,
        ev,
        study_seeds,
        workers=workers,
        utility="default",
        oracle=False,
        through_server=True,
    )
