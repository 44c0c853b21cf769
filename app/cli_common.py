"""What the `handover` commands share: printing a benchmark's result, and the Ray options.

stdout carries only a command's result (the table), its figures go to `--json` when asked.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

# Ray for the headless studies and the benchmarks that run many simulations (issue 17)
RayFlag = Annotated[
    bool,
    typer.Option(
        "--ray",
        help="run on Ray (pip install '.\\[ray]'): a local Ray of this machine's cores, or the "
        "cluster --ray-address names; every job a Ray task, the figures the local run's "
        "(bench/ray_engine.py; the cluster's CPUs replace --workers)",
    ),
]
RayAddress = Annotated[
    str | None,
    typer.Option(
        help="the Ray cluster to join (implies --ray): 'auto' (the cluster this machine "
        "belongs to), host:port (a head node) or ray://host:port (Ray Client: pip install "
        "'ray\\[client]')"
    ),
]


def ray_address_of(on_ray: bool, address: str | None) -> str | None:
    """The Ray address `--ray` / `--ray-address` ask for ("local" for --ray alone), or None."""
    if address is None and not on_ray:
        return None
    from bench.ray_engine import LOCAL

    return address or LOCAL


def report(table: str, figures: dict[str, Any], json_out: Path | None) -> None:
    """Print a benchmark's table on stdout and write its figures as JSON when asked."""
    typer.echo(table)
    if json_out is not None:
        from bench.jsonio import figures_json

        json_out.write_text(figures_json(figures))
