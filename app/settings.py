"""The server's settings: one class, read from the environment once
(docs/architecture.md#boundaries).

Every field can be set by an environment variable named ``HANDOVER_`` + the field name in
capitals, e.g. ``HANDOVER_DATABASE_URL=postgresql+psycopg://...``. Nothing else in the
project reads the environment; code that needs a setting calls :func:`get_settings`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from urllib.parse import urlsplit

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """What a deployment may change; every field has a default that runs on one machine."""

    model_config = SettingsConfigDict(
        env_prefix="HANDOVER_",
        env_ignore_empty=True,  # `HANDOVER_ADMIN_TOKEN=` means "not set", not "empty token"
        extra="ignore",
        frozen=True,
    )

    database_url: str = Field(
        default="sqlite:///handover.db",
        min_length=1,
        description="SQLAlchemy URL; the default SQLite file is relative to the working "
        "directory. PostgreSQL works through the same code.",
    )
    data_dir: Path = Field(
        default=Path("handover-data"),
        description="Where trajectories, replays and views are written, unless "
        "`storage_url` names another place.",
    )
    storage_url: str | None = Field(
        default=None,
        description="Keep the trials' files (trajectories, replays, views) at this fsspec "
        "URL instead of `data_dir`: `file:///srv/handover` (a folder, e.g. one shared by "
        "several machines), `memory://name` (this process's memory: tests only), or another "
        "fsspec protocol whose package is installed (`s3://bucket/prefix` with s3fs). The "
        "database stores keys relative to it. A file:// URL is taken as written (spaces "
        "as they are, not %20). Unset: `data_dir`.",
    )
    admin_token: str | None = Field(
        default=None,
        min_length=1,
        description="The admin's bearer token; when unset one is generated at first start, "
        "printed once and stored hashed.",
    )
    worker_processes: int = Field(default=2, ge=1, description="Simulation processes in the pool.")
    ray_address: str | None = Field(
        default=None,
        description="Run trial simulations and pair replays as Ray tasks (the `ray` extra): "
        "`local` (a Ray of `worker_processes` CPUs on this machine, loopback only), `auto` "
        "(the cluster this machine belongs to), `host:port` (a head node) or "
        "`ray://host:port` (Ray Client). Unset: a local process pool, and Ray is not "
        "imported.",
    )
    trial_lease_s: float = Field(
        default=15.0,
        gt=0,
        description="How long a running trial's claim lasts unless its server renews it "
        "(every third of this): a trial left running by a server that died is run again "
        "once its lease lapses.",
    )
    max_trial_attempts: int = Field(
        default=3, ge=1, description="How often a trial is tried before it stays failed."
    )
    hold_seconds: float = Field(
        default=180.0,
        gt=0,
        description="How long an item handed to a rater is kept for that rater.",
    )
    max_body_bytes: int = Field(default=65536, ge=1, description="Largest request body accepted.")
    raters_per_trial: int = Field(
        default=1,
        ge=1,
        description="Raters whose feedback a trial needs before its batch is complete.",
    )
    host: str = Field(
        default="127.0.0.1", min_length=1, description="Address `handover serve` binds."
    )
    port: int = Field(
        default=8000, ge=0, le=65535, description="Port `handover serve` binds (0: any free port)."
    )
    public_url: str | None = Field(
        default=None,
        description="The address raters open, e.g. `https://rating.example.org` behind a "
        "proxy or `http://localhost:8080` for a container's published port: every link the "
        "server prints starts with it. Unset: links name the host and port actually bound.",
    )
    join_failures_per_minute_per_address: int = Field(
        default=10,
        ge=1,
        description="Wrong or missing join codes one client address may send in a minute "
        "before its joins are refused with 429 (behind a proxy, every rater shares the "
        "proxy's address).",
    )
    join_failures_per_minute_per_session: int = Field(
        default=30,
        ge=1,
        description="Wrong or missing join codes one session may receive in a minute, from "
        "all addresses, before joins to it from addresses that sent a wrong code "
        "themselves are refused with 429.",
    )
    max_open_sessions: int = Field(
        default=100,
        ge=1,
        description="Sessions that are active or paused at once; creating, importing or "
        "reopening one more is refused (409) until one is finished.",
    )
    max_queued_trials: int = Field(
        default=10_000,
        ge=1,
        description="Trials queued across the open sessions, with the imported trials whose "
        "files wait to be re-simulated; a session created, imported or reopened whose "
        "trials would pass this is refused (409).",
    )
    slow_request_s: float = Field(
        default=1.0,
        gt=0,
        description="A request that takes longer than this (seconds) is logged once, at "
        "WARNING (`app.api.timing`).",
    )

    @field_validator("ray_address")
    @classmethod
    def _ray_address_has_a_form(cls, value: str | None) -> str | None:
        if value is None:
            return None
        from app.ray_cluster import check_address

        return check_address(value.strip())

    @field_validator("storage_url")
    @classmethod
    def _storage_url_is_known(cls, value: str | None) -> str | None:
        """A URL with a protocol fsspec knows and can load (its package installed)."""
        if value is None:
            return None
        value = value.strip()
        if "://" not in value:
            raise ValueError(f"must be a URL with a protocol (file:///path), got {value!r}")
        import fsspec

        protocol = value.split("://", 1)[0]
        try:
            fsspec.get_filesystem_class(protocol)
        except (ValueError, ImportError) as exc:
            raise ValueError(f"{value!r}: {exc}") from exc
        return value

    def storage_location(self) -> str:
        """Where the trials' files are: `storage_url`, else `data_dir` as an absolute path
        (not a file:// URL, whose percent-encoding of spaces and other characters fsspec
        would not undo)."""
        return self.storage_url or str(self.data_dir.resolve())

    @field_validator("public_url")
    @classmethod
    def _public_url_is_http(cls, value: str | None) -> str | None:
        """An http(s) URL with a host, kept without its trailing slash."""
        if value is None:
            return None
        parts = urlsplit(value.strip())
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise ValueError(f"must be an http:// or https:// URL with a host, got {value!r}")
        if parts.query or parts.fragment:
            raise ValueError(f"must not carry a query or fragment, got {value!r}")
        return value.strip().rstrip("/")


@functools.cache
def get_settings() -> Settings:
    """The settings, read from the environment on the first call and kept.

    Tests that change the environment call ``get_settings.cache_clear()``.
    """
    return Settings()
