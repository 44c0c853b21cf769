"""The headless study run through the server (`handover experiment --through-server`).

What is measured is what ships: each seed runs the protocol in the real services layer, not
in `HandoverStudy`. An in-process app (`app.main.create_app`, its orchestrator's process
pool and refits) on a SQLite file in a temporary folder holds one session configured as the
study is; its synthetic rater answers every open item through the admin route
`POST /api/sessions/{id}/synthetic-rater`, which asks `/next`'s item choice and stores each
answer with the feedback functions people's answers go through. When the session has
finished, every policy version it made is evaluated exactly as the headless study evaluates
its policies (`HandoverStudy.evaluate`: the same evaluation trials, rater and simulator),
and the records are summarised into the same table.

Both runs draw every random number from the same keys (app.learning.streams), so for the
same seed and config they make the same trials, answers and policies; what can differ is
floating-point rounding (the server stores ω, metrics, hyperparameters and policies as JSON
and sums the same terms in the same order, so the difference has been zero in our runs).
The model's latent reward of the evaluation trials is not measured here (the server keeps
no fit object), and the server's last refit after the final batch, whose policy draws no
trial, is not evaluated.
"""

from __future__ import annotations

import dataclasses
import math
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.db import models
from app.learning import raters
from app.learning.blas import single_threaded_blas
from app.learning.protocol import ProtocolConfig
from app.learning.study import BatchRecord, EvaluationConfig, HandoverStudy
from app.services.protocol import policy_from_row, protocol_config
from app.services.session_config import SessionConfig
from app.settings import Settings
from bench.experiment import (
    goals,
    jsonable,
    parameter_space,
    simulate_trial,
    summarise,
    worker_map,
)

# The synthetic rater's run seed: 0 answers as the headless study's rater does.
RATER_SEED = 0
POLL_S = 0.1


def session_config_for(config: ProtocolConfig, trials: int, seed: int) -> SessionConfig:
    """The session that runs `config` for `trials` trials; ValueError naming what a session
    cannot be configured with (the headless study's other settings)."""
    extra = (trials - config.n_initial) % config.batch_size
    if trials < config.n_initial or extra:
        raise ValueError(
            f"--through-server needs --trials = {config.n_initial} + a multiple of "
            f"{config.batch_size} (the server's last batch stops at max_trials, the headless "
            f"study's does not), got {trials}"
        )
    session = SessionConfig.model_validate(
        {
            "n_initial_trials": config.n_initial,
            "batch_size": config.batch_size,
            "max_trials": trials,
            "kl_bound": config.epsilon,
            "score_model": config.score_model,
            "reward_hyperparameters": "evidence" if config.learn_hyperparameters else "fixed",
            "reward_lengthscale": config.initial_lengthscale,
            "reward_signal_std": config.initial_signal_std,
            "query_strategy": config.query_strategy,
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
    )
    served = protocol_config(session)
    differ = [
        f.name
        for f in dataclasses.fields(config)
        if getattr(config, f.name) != getattr(served, f.name)
    ]
    if differ:
        raise ValueError(
            "--through-server runs what a session can be configured with; a session cannot "
            f"set {', '.join(differ)} (leave them at their defaults)"
        )
    return session


def run_session(
    session_config: SessionConfig, root: Path, *, workers: int, progress: Any = None
) -> str:
    """Run one session to its end in an in-process server on a SQLite file under `root`;
    its synthetic rater answers every item. Returns the database URL."""
    from fastapi.testclient import TestClient

    from app.main import create_app

    token = secrets.token_urlsafe(24)
    url = f"sqlite:///{root / 'handover.db'}"
    settings = Settings(
        database_url=url,
        data_dir=root / "data",
        admin_token=token,
        worker_processes=workers,
    )
    admin = {"Authorization": f"Bearer {token}"}
    with TestClient(create_app(settings)) as client:
        body = {"name": "through-server", "config": session_config.model_dump(mode="json")}
        created = client.post("/api/sessions", json=body, headers=admin)
        if created.status_code != 201:
            raise RuntimeError(f"the server refused the session: {created.text}")
        sid = created.json()["id"]
        seen = 0
        while True:
            status = client.get(f"/api/sessions/{sid}", headers=admin).json()
            if status.get("last_refit_error"):
                raise RuntimeError(f"a refit failed: {status['last_refit_error']}")
            version = int(status["progress"]["policy_version"])
            if progress is not None and version > seen:
                progress.update(version - seen)
                seen = version
            if status["state"] == "finished" and not status["progress"]["refitting"]:
                return url
            run = client.post(
                f"/api/sessions/{sid}/synthetic-rater", json={"seed": RATER_SEED}, headers=admin
            )
            if run.status_code != 200:
                raise RuntimeError(f"the synthetic rater was refused: {run.text}")
            if run.json()["answers"] == 0:
                time.sleep(POLL_S)


def session_records(
    url: str,
    config: ProtocolConfig,
    trials: int,
    evaluator: HandoverStudy,
) -> list[BatchRecord]:
    """One record per policy version that drew trials, as `HandoverStudy` records them:
    the version's evaluation (by `evaluator`), its batch's success and feedback, and the
    update that made it."""
    engine = create_engine(url)
    n_records = 1 + (trials - config.n_initial) // config.batch_size
    records = []
    try:
        with Session(engine) as db:
            session = db.scalars(select(models.LearningSession)).one()
            versions = db.scalars(
                select(models.PolicyVersion)
                .where(models.PolicyVersion.session_id == session.id)
                .order_by(models.PolicyVersion.version)
            ).all()
            rows = db.scalars(
                select(models.Trial)
                .where(models.Trial.session_id == session.id)
                .order_by(models.Trial.index_in_session)
            ).all()
            scores = db.scalars(select(models.Score).where(models.Score.withdrawn_at.is_(None)))
            prefs = db.scalars(
                select(models.Preference).where(models.Preference.withdrawn_at.is_(None))
            )
            batch_of = {t.id: t.batch_index for t in rows}
            scored = [batch_of[s.trial_id] for s in scores]
            compared = [(batch_of[p.trial_b_id], p.choice) for p in prefs]
            for version in versions[:n_records]:
                k = version.version
                batch = [t for t in rows if t.batch_index == k]
                fit = (
                    None
                    if version.reward_fit_id is None
                    else db.get(models.RewardFit, version.reward_fit_id)
                )
                report = version.update_report or {}
                evaluator.policy = policy_from_row(version)
                figures = evaluator.evaluate()
                figures.update(
                    latent_reward=math.nan,
                    latent_reward_static=math.nan,
                    latent_reward_dynamic=math.nan,
                )
                records.append(
                    BatchRecord(
                        trials=config.n_initial + k * config.batch_size,
                        batch_success_rate=float(
                            np.mean([bool((t.metrics or {}).get("success")) for t in batch])
                        ),
                        n_preferences=sum(
                            1 for b, c in compared if b == k and c not in ("equal", "cant_tell")
                        ),
                        n_ties=sum(1 for b, c in compared if b == k and c == "equal"),
                        n_scores=sum(1 for b in scored if b == k),
                        policy_mean_static=[
                            float(v)
                            for v in evaluator.policy_mean(
                                evaluator.evaluation.report_static_m_per_s
                            )
                        ],
                        policy_mean_dynamic=[
                            float(v)
                            for v in evaluator.policy_mean(
                                evaluator.evaluation.report_dynamic_m_per_s
                            )
                        ],
                        kl=None if k == 0 else report.get("kl"),
                        ess=None if k == 0 else report.get("ess"),
                        update_success=None if k == 0 else bool(report.get("success")),
                        reason="" if k == 0 else str(report.get("reason", "")),
                        refit_seconds=0.0 if fit is None else float(fit.seconds or 0.0),
                        **figures,
                    )
                )
    finally:
        engine.dispose()
    if len(records) < n_records:
        raise RuntimeError(f"the session made {len(records)} policy versions, expected {n_records}")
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
    n_records = 1 + (trials - cfg.n_initial) // cfg.batch_size
    per_seed: list[list[dict[str, Any]]] = []
    with tqdm(
        total=seeds * n_records, unit="policy", disable=not progress, desc="through server"
    ) as bar:
        for seed, session_config in zip(study_seeds, session_configs, strict=True):
            with tempfile.TemporaryDirectory(prefix="handover-through-server-") as tmp:
                url = run_session(session_config, Path(tmp), workers=workers, progress=bar)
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
                    records = session_records(url, cfg, trials, evaluator)
            per_seed.append([dict(vars(r)) for r in records])
    summary = summarise(per_seed, space.names)
    return {
        **summary,
        "goals": goals(summary, space.names),
        "per_seed": per_seed,
        "parameter_names": list(space.names),
        "seeds": seeds,
        "study_seeds": study_seeds,
        "workers": workers,
        "utility": "default",
        "oracle": False,
        "through_server": True,
        "config": jsonable(vars(cfg)),
        "report_static": ev.report_static_m_per_s,
        "report_dynamic": ev.report_dynamic_m_per_s,
    }
