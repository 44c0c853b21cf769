"""The group writer: several answers in one transaction, each answer on its own.

A job of the writer is `feedback.record_*(..., commit=False)`, as the answer routes queue
them. Groups are made deterministic here by holding the writer thread inside a first job
until the answers under test are queued behind it: it then takes them as one group.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Awaitable, Callable, Iterator
from typing import Any

import pytest
from sqlalchemy import Engine, func, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app.db import models
from app.db.engine import make_sessionmaker
from app.services import feedback, orchestrator, sessions
from app.services.errors import ConflictError, DomainError, NotFoundError
from app.services.feedback import Stored
from app.services.orchestrator import Orchestrator
from app.services.session_config import SessionConfig
from app.services.storage import Storage
from app.services.writing import GroupWriter, _Job
from tests.asyncs import run as run_async
from tests.factories import mark_done


@pytest.fixture
def make_db(engine: Engine) -> sessionmaker[Session]:
    return make_sessionmaker(engine)


@pytest.fixture
def study(make_db: sessionmaker[Session]) -> tuple[list[models.Rater], list[int]]:
    """Two raters and four done trials of one session (raters detached, as the API's are)."""
    with make_db() as db:
        session = sessions.create_session(
            db,
            name="g",
            config=SessionConfig.model_validate({"n_initial_trials": 4, "max_trials": 4}),
        )
        raters = [sessions.add_rater(db, session=session, name=n)[0] for n in ("a", "b")]
        ids = list(db.scalars(select(models.Trial.id).order_by(models.Trial.id)))
        mark_done(db, ids)
        for rater in raters:
            db.expunge(rater)
    return raters, ids


def _score(
    rater: models.Rater, trial_id: int, score: int, client_id: str
) -> Callable[[Session], Stored]:
    return lambda db: feedback.record_score(
        db, rater=rater, trial_id=trial_id, score=score, client_id=client_id, commit=False
    )


def _in_one_group(writer: GroupWriter, jobs: list[Callable[[Session], Any]]) -> list[Any]:
    """Run the jobs as ONE group (behind a first job that waits until all are queued);
    each job's result, or the exception it got."""
    entered, release = threading.Event(), threading.Event()

    def hold(_: Session) -> None:
        entered.set()
        assert release.wait(10)

    async def main() -> list[Any]:
        first = asyncio.ensure_future(writer.run(hold))
        assert await asyncio.to_thread(entered.wait, 10)  # the writer thread waits in it
        runs: list[Awaitable[Any]] = [writer.run(job) for job in jobs]
        tasks = [asyncio.ensure_future(run) for run in runs]
        await asyncio.sleep(0)  # every run has queued its job
        release.set()
        await first
        return list(await asyncio.gather(*tasks, return_exceptions=True))

    groups_before = writer.groups
    results = run_async(main())
    assert writer.groups - groups_before >= 2
    return results


@pytest.fixture
def writer(make_db: sessionmaker[Session]) -> Iterator[GroupWriter]:
    writer = GroupWriter(make_db, expected=(DomainError,))
    writer.start()
    yield writer
    writer.stop()


def _live_scores(make_db: sessionmaker[Session]) -> list[tuple[int, int, int]]:
    with make_db() as db:
        return [
            (r, t, s)
            for r, t, s in db.execute(
                select(models.Score.rater_id, models.Score.trial_id, models.Score.score)
                .where(models.Score.withdrawn_at.is_(None))
                .order_by(models.Score.id)
            )
        ]


def test_a_rejected_answer_in_a_group_gets_its_error_and_the_others_are_stored(
    writer: GroupWriter, make_db: sessionmaker[Session], study: tuple[list[models.Rater], list[int]]
) -> None:
    (a, b), trials = study
    results = _in_one_group(
        writer,
        [
            _score(a, trials[0], 7, "a1"),
            _score(a, 999_999, 5, "a2"),  # no such trial
            _score(b, trials[1], 3, "b1"),
            _score(a, trials[0], 8, "a3"),  # an edit of the group's first answer
        ],
    )
    assert writer.largest_group == 4
    first, missing, other, edit = results
    assert isinstance(first, Stored) and first.created and first.score == 7
    assert isinstance(missing, NotFoundError)
    assert missing.message == "trial: trial 999999 does not exist"
    assert isinstance(other, Stored) and other.created
    assert isinstance(edit, Stored) and edit.created and edit.score == 8
    assert _live_scores(make_db) == [(b.id, trials[1], 3), (a.id, trials[0], 8)]
    with make_db() as db:
        replaced = db.get_one(models.Score, first.id)
        assert replaced.withdrawn_at is not None and replaced.replaced_by_id == edit.id
        assert db.scalar(select(func.count()).select_from(models.Submission)) == 3


def test_a_retry_inside_the_same_group_returns_the_answer_stored_just_before(
    writer: GroupWriter, make_db: sessionmaker[Session], study: tuple[list[models.Rater], list[int]]
) -> None:
    (a, _), trials = study
    stored, retry, conflict = _in_one_group(
        writer,
        [
            _score(a, trials[2], 4, "same"),
            _score(a, trials[2], 4, "same"),
            _score(a, trials[2], 9, "same"),
        ],
    )
    assert isinstance(stored, Stored) and stored.created
    assert isinstance(retry, Stored) and not retry.created
    assert (retry.id, retry.score, retry.trial_id) == (stored.id, 4, trials[2])
    assert isinstance(conflict, ConflictError)
    assert _live_scores(make_db) == [(a.id, trials[2], 4)]


def test_an_unexpected_failure_rolls_the_group_back_and_its_answers_run_one_by_one(
    writer: GroupWriter, make_db: sessionmaker[Session], study: tuple[list[models.Rater], list[int]]
) -> None:
    (a, b), trials = study

    def broken(db: Session) -> None:  # writes, then fails outside any savepoint
        db.execute(
            text(
                "INSERT INTO submissions (rater_id, client_id, kind, created_at) "
                "VALUES (:r, 'orphan', 'score', CURRENT_TIMESTAMP)"
            ),
            {"r": a.id},
        )
        db.execute(
            text(
                "INSERT INTO submissions (rater_id, client_id, kind, created_at) "
                "VALUES (:r, 'orphan', 'score', CURRENT_TIMESTAMP)"
            ),
            {"r": a.id},
        )

    first, bad, last = _in_one_group(
        writer, [_score(a, trials[0], 2, "a1"), broken, _score(b, trials[0], 6, "b1")]
    )
    assert isinstance(bad, IntegrityError)
    assert isinstance(first, Stored) and first.created
    assert isinstance(last, Stored) and last.created
    assert _live_scores(make_db) == [(a.id, trials[0], 2), (b.id, trials[0], 6)]
    with make_db() as db:  # nothing of the broken job was kept
        assert (
            db.scalar(
                select(func.count())
                .select_from(models.Submission)
                .where(models.Submission.client_id == "orphan")
            )
            == 0
        )


def test_an_answer_is_committed_when_its_result_arrives(
    writer: GroupWriter, engine: Engine, study: tuple[list[models.Rater], list[int]]
) -> None:
    (a, _), trials = study
    stored = run_async(writer.run(_score(a, trials[3], 10, "c")))
    with engine.connect() as other:  # another connection sees it: it is committed
        assert (
            other.execute(select(models.Score.score).where(models.Score.id == stored.id)).scalar()
            == 10
        )


def test_a_stopped_writer_refuses_new_answers(make_db: sessionmaker[Session]) -> None:
    writer = GroupWriter(make_db)
    writer.start()
    writer.stop()
    with pytest.raises(RuntimeError, match="not running"):
        run_async(writer.run(lambda db: None))


def test_an_answer_queued_as_the_writer_stops_gets_an_error_not_silence(
    make_db: sessionmaker[Session],
) -> None:
    """run() checked that the writer accepts, then the thread ended before the job was
    queued: stop() must still answer it (a request would otherwise wait forever)."""
    writer = GroupWriter(make_db)
    writer.start()

    async def race() -> None:
        thread = writer._thread
        assert thread is not None
        writer._queue.put(None)  # the thread ends, as at stop() ...
        await asyncio.to_thread(thread.join, 5.0)
        assert not thread.is_alive()
        loop = asyncio.get_running_loop()
        future: asyncio.Future[Any] = loop.create_future()
        writer._queue.put(_Job(lambda db: None, future, loop))  # ... and then the job came
        await asyncio.to_thread(writer.stop)
        with pytest.raises(RuntimeError, match="stopped"):
            await asyncio.wait_for(future, 5.0)

    run_async(race())


def test_answers_arriving_together_share_one_batch_check(
    make_db: sessionmaker[Session],
    study: tuple[list[models.Rater], list[int]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    reads: list[int] = []
    orch = Orchestrator(make_db, store=Storage("memory://group-writer"), workers=1, max_attempts=1)
    monkeypatch.setattr(
        orch._refits, "refit_inputs", lambda db, session_id, forced: reads.append(session_id)
    )

    async def settled(n_reads: int) -> None:
        for _ in range(1000):
            idle = 1 not in orch._refits.busy and 1 not in orch._refits.checks_pending
            if idle and len(reads) >= n_reads:
                return
            await asyncio.sleep(orchestrator.BATCH_CHECK_DELAY_S)

    async def main() -> None:
        orch._loop_tasks.loop = asyncio.get_running_loop()
        for _ in range(20):  # twenty answers of one session, all before the check reads
            orch.check_session(1)
        await settled(1)
        assert reads == [1]
        orch.check_session(1)  # a later answer gets a check of its own
        await settled(2)

    run_async(main())
    assert reads == [1, 1]
