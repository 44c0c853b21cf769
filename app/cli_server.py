"""`handover serve | export | import | openapi`: the rating server, its session files and
its OpenAPI schema."""

from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from sqlalchemy.orm import Session, sessionmaker


def serve(
    host: Annotated[
        str | None, typer.Option(help="address to bind (default: the setting, 127.0.0.1)")
    ] = None,
    port: Annotated[int | None, typer.Option(help="port (default: the setting, 8000)")] = None,
    demo: Annotated[
        bool,
        typer.Option(
            envvar="HANDOVER_DEMO",
            help="create a demo session in an empty database (the Docker image: off)",
        ),
    ] = True,
) -> None:
    """Run the rating server: migrations applied, trials simulated in a process pool.

    Once uvicorn has bound its socket the server prints its links (the rating station, and
    the demo session's join link when it was just created) with the host and port actually
    bound, or under HANDOVER_PUBLIC_URL when that is set (a proxy or a container's published
    port).

    One server per database: before anything else it takes the database's server lock
    (app.services.server_lock); when another server holds it, it prints one line naming
    that server and exits with status 1, having changed nothing.
    """
    from app.services import server_lock
    from app.services.storage import Storage
    from app.settings import get_settings

    settings = get_settings()
    bind_host, bind_port = host or settings.host, settings.port if port is None else port
    try:  # before the app's imports, which take seconds: a refusal comes at once
        lock = server_lock.acquire(
            settings.database_url,
            server_lock.holder_description("handover serve", bound_url([(bind_host, bind_port)])),
            Storage(settings.storage_location()).local_root,
        )
    except server_lock.ServerAlreadyRunningError as exc:
        print(f"handover: {exc.message}; not starting", file=sys.stderr, flush=True)
        raise typer.Exit(1) from None
    try:
        import uvicorn

        from app.main import create_app

        app = create_app(settings, demo=demo, lock=lock)
        config = uvicorn.Config(
            app,
            host=bind_host,
            port=bind_port,
            log_level="info",
            log_config=log_config(),
            workers=1,
        )

        class AnnouncingServer(uvicorn.Server):
            async def startup(self, sockets: list[socket.socket] | None = None) -> None:
                await super().startup(sockets)
                if self.started:
                    bound = bound_url(
                        [s.getsockname() for server in self.servers for s in server.sockets]
                    )
                    # the address bound: with port 0, the one chosen now
                    lock.describe(server_lock.holder_description("handover serve", bound))
                    for line in announcement(
                        settings.public_url or bound, getattr(app.state, "demo_join_path", None)
                    ):
                        print(line, file=sys.stderr, flush=True)

        AnnouncingServer(config).run()
    finally:
        lock.release()


def log_config() -> dict[str, Any]:
    """uvicorn's logging, and the server's own loggers (`handover.*`: trials stored,
    requeued, refits) at INFO on the same stderr handler, so an operator sees what the
    server did with each trial."""
    import copy

    from uvicorn.config import LOGGING_CONFIG

    config: dict[str, Any] = copy.deepcopy(LOGGING_CONFIG)
    config["loggers"]["handover"] = {"handlers": ["default"], "level": "INFO", "propagate": False}
    return config


def bound_url(addresses: list[Any]) -> str:
    """The http URL of the first bound address (socket.getsockname() values, (host, port)
    or (host, port, flow, scope)); a wildcard address is named by this machine's host name,
    which other machines on the network can open."""
    host, port = str(addresses[0][0]), int(addresses[0][1])
    if host in ("0.0.0.0", "::", ""):
        host = socket.gethostname()
    if ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{port}"


def announcement(base_url: str, demo_join_path: str | None) -> list[str]:
    """The lines `handover serve` prints once it listens: every link starts with base_url."""
    lines = [f"handover: rating station at {base_url}/ui/"]
    if demo_join_path is not None:
        lines.append(f"handover: raters join the demo session at {base_url}{demo_join_path}")
    return lines


def _open_db() -> sessionmaker[Session]:
    """Sessions on the configured database, migrated to the newest schema first."""
    from app.db.engine import make_engine, make_sessionmaker, upgrade_to_head
    from app.settings import get_settings

    settings = get_settings()
    upgrade_to_head(settings.database_url)
    return make_sessionmaker(make_engine(settings.database_url))


def export(
    session: Annotated[int, typer.Argument(help="the session's id")],
    out: Annotated[Path, typer.Option(help="file to write")],
    format: Annotated[Literal["json", "csv"], typer.Option(help="json, or csv (a zip)")] = "json",
) -> None:
    """Write a session's export (the same formats as GET /api/sessions/{id}/export)."""
    from app.db import models
    from app.services import export as exporting

    with _open_db()() as db:
        row = db.get(models.LearningSession, session)
        if row is None:
            raise typer.BadParameter(f"session {session} does not exist", param_hint="SESSION")
        data = exporting.export_session(db, row)
    payload = (
        json.dumps(data, indent=1).encode() if format == "json" else exporting.export_csv_zip(data)
    )
    partial = out.with_name(out.name + f".{os.getpid()}.part")
    partial.write_bytes(payload)
    partial.replace(out)
    typer.echo(
        json.dumps({"session": session, "format": format, "out": str(out), "bytes": len(payload)})
    )


def import_(
    file: Annotated[Path, typer.Argument(help="a JSON export")],
) -> None:
    """Import a JSON export as a new session; print its new id."""
    from app.services import export as exporting

    try:
        data = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise typer.BadParameter(f"{file}: {exc}", param_hint="FILE") from exc
    with _open_db()() as db:
        try:
            session, n_trials, n_feedback = exporting.import_session(db, data)
        except exporting.ExportFormatError as exc:
            raise typer.BadParameter(str(exc), param_hint="FILE") from exc
    typer.echo(json.dumps({"session": session.id, "trials": n_trials, "feedback": n_feedback}))


def openapi(
    out: Annotated[
        Path | None,
        typer.Option(help="file to write (docs/openapi.json in the repository); default: stdout"),
    ] = None,
) -> None:
    """Write the server's OpenAPI schema (what /openapi.json answers), keys sorted."""
    from app.api.openapi import schema_json
    from app.main import create_app
    from app.settings import Settings

    # The schema depends on the routes alone: the app is built, never started, so no
    # database is opened.
    text = schema_json(
        create_app(Settings(database_url="sqlite://"), migrate=False, run_orchestrator=False)
    )
    if out is None:
        typer.echo(text, nl=False)
        return
    out.write_text(text, encoding="utf-8")


def bench_server(
    capacity_s: Annotated[float, typer.Option(help="seconds of the capacity test")] = 10.0,
    study_s: Annotated[float, typer.Option(help="seconds of the 32-rater study load")] = 60.0,
    workers: Annotated[int, typer.Option(help="trial processes of the server")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    capacity_only: Annotated[bool, typer.Option(help="only the capacity test")] = False,
    repeats: Annotated[
        int, typer.Option(min=1, help="capacity runs, each on a fresh server (median and range)")
    ] = 1,
    client: Annotated[
        str, typer.Option(help="the capacity clients' HTTP library: aiohttp or httpx")
    ] = "aiohttp",
    study_repeats: Annotated[
        int, typer.Option(min=1, help="study-load runs, each on a fresh server (median)")
    ] = 1,
) -> None:
    """The rating server under load: capacity, a 32-rater study, batch turnaround."""
    from bench.server_load import run_benchmark
    from bench.server_load_table import format_table

    figures = run_benchmark(
        capacity_s=capacity_s,
        study_s=study_s,
        workers=workers,
        capacity_only=capacity_only,
        repeats=repeats,
        study_repeats=study_repeats,
        client_library=client,
    )
    typer.echo(format_table(figures))
    if json_out is not None:
        from bench.jsonio import figures_json

        json_out.write_text(figures_json(figures, sort_keys=True))


def bench_station(
    raters: Annotated[str, typer.Option(help="numbers of raters at once, comma-separated")] = "1,8",
    items: Annotated[int, typer.Option(min=2, help="answers each rater gives")] = 11,
    workers: Annotated[int, typer.Option(help="trial processes of the server")] = 2,
    api_raters: Annotated[
        int,
        typer.Option(min=0, help="more raters answering through the API at a watching pace"),
    ] = 0,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
) -> None:
    """The rating station in Chromium: from an answer to the next replay playing."""
    from bench.station import format_table, run_benchmark

    try:
        counts = tuple(int(v) for v in raters.split(","))
    except ValueError as exc:
        raise typer.BadParameter(
            f"not a comma-separated list of numbers: {raters!r}", param_hint="--raters"
        ) from exc
    if not counts or min(counts) < 1:
        raise typer.BadParameter("each number of raters must be at least 1", param_hint="--raters")
    try:
        figures = run_benchmark(counts, items=items, workers=workers, api_raters=api_raters)
    except RuntimeError as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(format_table(figures))
    if json_out is not None:
        from bench.jsonio import figures_json

        json_out.write_text(figures_json(figures, sort_keys=True))


def register_server_commands(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add serve, export, import and openapi to `handover`, and `server` and `station` to
    `handover bench`."""
    app.command()(serve)
    app.command()(export)
    app.command("import")(import_)
    app.command()(openapi)
    bench_app.command("server")(bench_server)
    bench_app.command("station")(bench_station)
