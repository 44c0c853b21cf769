"""Each kind of service refusal reaches the client as its HTTP status, message intact."""

from __future__ import annotations

import pytest

from app.api.errors import http_error
from app.services.errors import (
    ConflictError,
    DomainError,
    ForbiddenError,
    InvalidError,
    NotFoundError,
)


@pytest.mark.parametrize(
    "kind, status",
    [
        (NotFoundError, 404),
        (InvalidError, 422),
        (ConflictError, 409),
        (ForbiddenError, 403),
        (DomainError, 400),
    ],
)
def test_a_refusal_keeps_its_message_and_gets_its_kinds_status(
    kind: type[DomainError], status: int
) -> None:
    exc = http_error(kind("trial 7 does not exist"))
    assert exc.status_code == status
    assert exc.detail == "trial 7 does not exist"


def test_a_refusal_of_a_narrower_kind_gets_its_parents_status() -> None:
    class TrialMissingError(NotFoundError):
        pass

    assert http_error(TrialMissingError("trial 7 does not exist")).status_code == 404
