"""An export imported as a new session keeps what refers to its raters, under their new ids."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.db import models
from app.services import sessions
from app.services.export_json import export_session
from app.services.refits import NOISE_BY_RATER, SCORE_NOISE_BY_RATER
from app.services.session_config import SessionConfig
from app.services.session_import import import_session


def test_the_fits_noise_scales_follow_the_raters_new_ids(db: Session) -> None:
    """Both kinds' (a fit with a noise scale per kind)."""
    config = SessionConfig.model_validate(
        {
            "n_initial_trials": 2,
            "batch_size": 2,
            "max_trials": 4,
            "rater_noise": "per_rater_and_kind",
        }
    )
    session = sessions.create_session(db, name="noisy", config=config)
    ada, _ = sessions.add_rater(db, session=session, name="Ada")
    bob, _ = sessions.add_rater(db, session=session, name="Bob")
    kappa = {str(ada.id): 0.4, str(bob.id): 2.5}
    db.add(
        models.RewardFit(
            session_id=session.id,
            hyperparameters={
                "signal_std": 1.0,
                NOISE_BY_RATER: kappa,
                SCORE_NOISE_BY_RATER: {str(ada.id): 3.0, str(bob.id): 1 / 3.0},
            },
            log_evidence=-3.0,
            feedback_rows={},
            n_trials=2,
            seconds=0.1,
            trigger="batch",
        )
    )
    db.commit()
    copy, _, _ = import_session(db, export_session(db, session))
    db.commit()
    names = {r.name: r.id for r in db.query(models.Rater).filter_by(session_id=copy.id)}
    assert set(names) == {"Ada", "Bob"} and names["Ada"] != ada.id
    stored = db.query(models.RewardFit).filter_by(session_id=copy.id).one().hyperparameters
    assert stored[NOISE_BY_RATER] == {str(names["Ada"]): 0.4, str(names["Bob"]): 2.5}
    assert stored[SCORE_NOISE_BY_RATER] == {str(names["Ada"]): 3.0, str(names["Bob"]): 1 / 3.0}
