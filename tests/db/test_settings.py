"""The settings: defaults, environment overrides, and errors that name the field."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from pathlib import Path

import pytest
from pydantic import ValidationError

from app.settings import Settings, get_settings


@pytest.fixture(autouse=True)
def clean_environment(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    for name in Settings.model_fields:
        monkeypatch.delenv(f"HANDOVER_{name.upper()}", raising=False)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_defaults() -> None:
    settings = Settings()
    assert settings.database_url == "sqlite:///handover.db"
    assert settings.data_dir == Path("handover-data")
    assert settings.admin_token is None
    assert (settings.worker_processes, settings.max_trial_attempts) == (2, 3)
    assert settings.hold_seconds == 180.0
    assert settings.max_body_bytes == 65536
    assert settings.raters_per_trial == 1
    assert (settings.host, settings.port) == ("127.0.0.1", 8000)
    assert (settings.ray_address, settings.trial_lease_s) == (None, 15.0)
    assert settings.storage_url is None
    assert settings.storage_location() == str(Path("handover-data").resolve())


@pytest.mark.parametrize("url", ["file:///srv/handover", "memory://handover"])
def test_a_storage_url_of_a_known_protocol_is_where_the_files_go(
    monkeypatch: pytest.MonkeyPatch, url: str
) -> None:
    monkeypatch.setenv("HANDOVER_STORAGE_URL", url)
    assert get_settings().storage_location() == url


@pytest.mark.parametrize(
    "address", ["local", "auto", "10.0.0.5:6379", "ray://head.example.org:10001", "[::1]:6379"]
)
def test_every_form_of_a_ray_address_is_taken(
    monkeypatch: pytest.MonkeyPatch, address: str
) -> None:
    monkeypatch.setenv("HANDOVER_RAY_ADDRESS", address)
    assert get_settings().ray_address == address


def test_environment_variables_override_the_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HANDOVER_DATABASE_URL", "postgresql+psycopg://lab@db/handover")
    monkeypatch.setenv("HANDOVER_WORKER_PROCESSES", "4")
    monkeypatch.setenv("HANDOVER_DATA_DIR", "/srv/handover")
    monkeypatch.setenv("HANDOVER_ADMIN_TOKEN", "secret")
    settings = get_settings()
    assert settings.database_url == "postgresql+psycopg://lab@db/handover"
    assert settings.worker_processes == 4
    assert settings.data_dir == Path("/srv/handover")
    assert settings.admin_token == "secret"


def test_an_empty_variable_means_unset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HANDOVER_ADMIN_TOKEN", "")
    assert get_settings().admin_token is None


def test_settings_are_read_once(monkeypatch: pytest.MonkeyPatch) -> None:
    first = get_settings()
    monkeypatch.setenv("HANDOVER_PORT", "9000")
    assert get_settings() is first
    assert get_settings().port == 8000


@pytest.mark.parametrize(
    ("variable", "value"),
    [
        ("HANDOVER_WORKER_PROCESSES", "0"),
        ("HANDOVER_WORKER_PROCESSES", "two"),
        ("HANDOVER_PORT", "70000"),
        ("HANDOVER_HOLD_SECONDS", "-1"),
        ("HANDOVER_RATERS_PER_TRIAL", "0"),
        ("HANDOVER_RAY_ADDRESS", "head.example.org"),  # no port
        ("HANDOVER_RAY_ADDRESS", "ray://head:99999"),
        ("HANDOVER_TRIAL_LEASE_S", "0"),
        ("HANDOVER_STORAGE_URL", "/srv/handover"),  # a path, not a URL
        ("HANDOVER_STORAGE_URL", "nosuch://bucket"),  # no such protocol
    ],
)
def test_a_bad_value_names_the_field(
    monkeypatch: pytest.MonkeyPatch, variable: str, value: str
) -> None:
    monkeypatch.setenv(variable, value)
    field = variable.removeprefix("HANDOVER_").lower()
    with pytest.raises(ValidationError) as raised:
        get_settings()
    errors = raised.value.errors()
    assert [error["loc"] for error in errors] == [(field,)]
    assert field in str(raised.value)


@pytest.mark.skipif(importlib.util.find_spec("s3fs") is not None, reason="s3fs is installed")
def test_a_storage_url_whose_package_is_missing_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HANDOVER_STORAGE_URL", "s3://bucket/prefix")
    with pytest.raises(ValidationError, match="Install s3fs"):
        get_settings()


def test_a_loopback_ray_address_is_told_from_a_cluster_of_several_machines() -> None:
    from app.ray_cluster import on_loopback

    assert on_loopback("127.0.0.1:6379") and on_loopback("ray://localhost:10001")
    assert on_loopback("[::1]:6379")
    assert not on_loopback("10.0.0.5:6379") and not on_loopback("ray://head.example.org:1")


def test_a_ray_head_that_is_not_there_is_named_at_once() -> None:
    """Ray retries a missing head for a minute or more; connect asks the port first."""
    import socket
    import time

    from app import ray_cluster

    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{s.getsockname()[1]}"
        start = time.monotonic()
        with pytest.raises(ValueError, match=f"cannot join the Ray cluster at '{address}'"):
            ray_cluster.connect(address)
    assert time.monotonic() - start < ray_cluster.CONNECT_TIMEOUT_S + 5
