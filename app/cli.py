"""`handover` command line: simulate one trial, calibrate the fingers, run benchmarks.

stdout carries only each command's result (JSON or the benchmark table); PyBullet's and
viser's banners and all logs go to stderr.

One typer command per function, each a thin adapter (parse the options, call the app or
the study, print). The benchmarks are app/cli_bench.py's (`handover bench ...`), the
server's commands app/cli_server.py's, what they share app/cli_common.py's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli_bench import bench_app
from app.cli_common import RayAddress, RayFlag, ray_address_of, report
from app.cli_server import register_server_commands
from app.learning.protocol import ProtocolConfig
from sim.world import stdout_to_stderr

_PROTOCOL = ProtocolConfig()  # the protocol's defaults, which `experiment` offers as its own
app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Handover Lab: learn dynamic robot-to-human handover from feedback.",
)
app.add_typer(bench_app, name="bench")


def _parse_params(text: str) -> Any:
    from sim.params import ControllerParams

    if text == "default":
        return ControllerParams.initial_mean()
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise typer.BadParameter(f"--params is neither 'default' nor JSON: {exc}") from exc
    try:
        if isinstance(value, dict):
            return ControllerParams.from_mapping(value)
        from sim.params import validate

        return validate(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc


@app.command()
def simulate(
    speed: Annotated[float, typer.Option(help="true approach speed of the person's hand, m/s")],
    seed: Annotated[int, typer.Option(help="seed of the person and the tracker")] = 0,
    params: Annotated[
        str, typer.Option(help="ω as JSON (a list of 7 or an object by name) or 'default'")
    ] = "default",
    out: Annotated[Path, typer.Option(help="directory for trajectory, sidecar, replay")] = Path(
        "trial"
    ),
) -> None:
    """Run one handover; write trajectory.npz/.json and replay.viser; print the metrics."""
    omega = _parse_params(params)
    with stdout_to_stderr():
        from sim import replay
        from sim.trial import run_trial

        try:
            result = run_trial(speed, omega, seed)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from exc
        result.trajectory.save(out)
        replay.write_replay(replay.single_replay(result.trajectory), out / "replay.viser")
    typer.echo(json.dumps(result.metrics.as_dict(), sort_keys=True))


@app.command()
def calibrate() -> None:
    """Find p_min, the finger command that barely holds the bottle; print it as JSON."""
    with stdout_to_stderr():
        from sim.calibration import calibrate_p_min

        value = calibrate_p_min()
    typer.echo(json.dumps({"p_min_counts": value}))


@app.command()
def experiment(
    trials: Annotated[int, typer.Option(help="trials per seed (40 initial, then batches)")] = 150,
    seeds: Annotated[
        int, typer.Option(help="independent studies (seeds first-seed .. first-seed + n - 1)")
    ] = 5,
    first_seed: Annotated[
        int, typer.Option(help="the first study seed (runs split over seeds can be pooled)")
    ] = 0,
    utility: Annotated[
        str | None,
        typer.Option(
            help="the rater's ground truth as path/file.py:function (default: raters.py's)"
        ),
    ] = None,
    workers: Annotated[int, typer.Option(help="simulation worker processes")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    plot: Annotated[Path | None, typer.Option(help="also write a PNG plot here")] = None,
    initial_trials: Annotated[
        int, typer.Option(help="initial trials (the paper: 40)")
    ] = _PROTOCOL.n_initial_trials,
    batch_size: Annotated[
        int, typer.Option(help="trials per update (the paper: 10)")
    ] = _PROTOCOL.batch_size,
    eval_seeds: Annotated[int, typer.Option(help="evaluation seeds per context")] = 3,
    score_model: Annotated[
        str, typer.Option(help="score likelihood: gaussian (the paper's) or ordinal")
    ] = _PROTOCOL.score_model,
    query: Annotated[
        str,
        typer.Option(
            help="which pair to ask: consecutive (the paper's), random, nearest (the earlier "
            "trials of the closest contexts), information (BALD) or eubo"
        ),
    ] = _PROTOCOL.query_strategy,
    comparisons: Annotated[
        int,
        typer.Option(help="earlier trials each new trial is compared with (random and nearest)"),
    ] = _PROTOCOL.comparisons_per_trial,
    reward_hyperparameters: Annotated[
        str,
        typer.Option(
            help="the reward GP's signal std and lengthscales: evidence (the paper's: fitted "
            "on the evidence at every refit, from --reward-signal-std and "
            "--reward-lengthscale) or fixed (held at them)"
        ),
    ] = _PROTOCOL.reward_hyperparameters,
    reward_lengthscale: Annotated[
        float,
        typer.Option(help="the reward GP's (initial) lengthscale over the normalised inputs"),
    ] = _PROTOCOL.reward_lengthscale,
    reward_signal_std: Annotated[
        float, typer.Option(help="the reward GP's (initial) signal std on the score scale")
    ] = _PROTOCOL.reward_signal_std,
    rater_noise: Annotated[
        str,
        typer.Option(
            help="shared (the paper's: one comparison and score noise for every rater) or "
            "per_rater (ours: a noise scale per rater fitted on the evidence, with the GP's "
            "hyperparameters or alone when they are fixed; one rater alone keeps scale 1: "
            "give a panel with --raters) or per_rater_and_kind (ours: two per rater, one "
            "for its comparisons and one for its scores)"
        ),
    ] = _PROTOCOL.rater_noise,
    kl_bound: Annotated[
        float, typer.Option(help="C-REPS KL bound per update (the paper: 0.5)")
    ] = _PROTOCOL.kl_bound,
    artificial: Annotated[
        int, typer.Option(help="artificial samples per policy update (the paper: 500)")
    ] = _PROTOCOL.n_artificial,
    oracle: Annotated[
        bool,
        typer.Option(
            help="score the artificial samples by the rater's TRUE utility of a simulated "
            "handover each instead of the reward model (the protocol's ceiling; "
            "--artificial simulations per update)"
        ),
    ] = False,
    contexts: Annotated[
        str,
        typer.Option(
            help="the people's approach speeds: authors (the paper's, 0.1-0.6 m/s) or runner "
            "(ours, dynamic at 0.6-1.2 m/s); trials and evaluation"
        ),
    ] = "authors",
    protocol_preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            help="a protocol preset (app/learning/presets.py): paper (as published) or "
            "recommended (ours, the best measured); sets the reward model and the KL bound, "
            "over --reward-hyperparameters, --reward-lengthscale, --reward-signal-std and "
            "--kl-bound",
        ),
    ] = None,
    panel: Annotated[
        str | None,
        typer.Option(
            "--raters",
            help="a panel of synthetic raters who answer in turn, as a JSON list (or a file "
            'of one) of {"name", "compare_noise", "score_noise", "tie_threshold", '
            '"score_offset", "scale": [low, high], "random"} (app/learning/rater_panel.py)',
        ),
    ] = None,
    raters_per_trial: Annotated[
        int,
        typer.Option(
            help="with --raters, how many of the panel's raters answer each trial (the same "
            "queries, each its own draws; the server's raters_per_trial)",
        ),
    ] = 1,
    through_server: Annotated[
        bool,
        typer.Option(
            help="run each seed as a session of an in-process server (its orchestrator, "
            "refits and synthetic rater, on a SQLite file) instead of the headless loop: the "
            "same table, from what the server ships (bench/experiment_server.py)"
        ),
    ] = False,
    on_ray: RayFlag = False,
    ray_address: RayAddress = None,
) -> None:
    """The headless study: the paper's protocol on the simulator with a synthetic rater."""
    from app.learning.contexts import preset
    from app.learning.evaluation import EvaluationConfig
    from app.learning.presets import with_preset
    from app.learning.protocol import RATER_NOISE, REWARD_HYPERPARAMETERS, ProtocolConfig
    from app.learning.queries import STRATEGIES
    from app.learning.rater_panel import parse_panel
    from app.learning.reward import SCORE_MODELS
    from bench.experiment import run_benchmark
    from bench.experiment_server import run_through_server
    from bench.experiment_table import format_table, write_plot

    def not_one_of(option: str, value: str, names: tuple[str, ...]) -> ValueError:
        return ValueError(f"{option} must be one of {', '.join(names)}, got {value!r}")

    try:
        if reward_hyperparameters not in REWARD_HYPERPARAMETERS:
            raise not_one_of(
                "--reward-hyperparameters", reward_hyperparameters, REWARD_HYPERPARAMETERS
            )
        if score_model not in SCORE_MODELS:
            raise not_one_of("--score-model", score_model, SCORE_MODELS)
        if query not in STRATEGIES:
            raise not_one_of("--query", query, STRATEGIES)
        if rater_noise not in RATER_NOISE:
            raise not_one_of("--rater-noise", rater_noise, RATER_NOISE)
        for option, value in (
            ("--kl-bound", kl_bound),
            ("--reward-lengthscale", reward_lengthscale),
            ("--reward-signal-std", reward_signal_std),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{option} must be positive and finite, got {value}")
        config = (
            ProtocolConfig(
                n_initial_trials=initial_trials,
                batch_size=batch_size,
                score_model=score_model,
                query_strategy=query,
                comparisons_per_trial=comparisons,
                kl_bound=kl_bound,
                n_artificial=artificial,
                reward_hyperparameters=reward_hyperparameters,
                reward_lengthscale=reward_lengthscale,
                reward_signal_std=reward_signal_std,
                rater_noise=rater_noise,
            )
            .with_contexts(preset(contexts))
            .validate()
        )
        if protocol_preset is not None:
            config = with_preset(config, protocol_preset).validate()
        if eval_seeds < 1:
            raise ValueError(f"eval_seeds must be at least 1, got {eval_seeds}")
        evaluation = EvaluationConfig.for_preset(
            preset(contexts), seeds=tuple(910_001 + i for i in range(eval_seeds))
        )
        if through_server and (
            utility is not None or oracle or panel is not None or raters_per_trial != 1
        ):
            raise ValueError(
                "--through-server runs the server's own rater: no --utility, --oracle, "
                "--raters or --raters-per-trial"
            )
        ray_address = ray_address_of(on_ray, ray_address)
        if through_server and ray_address is not None:
            raise ValueError("--through-server runs an in-process server: no --ray")
        raters_panel = None if panel is None else parse_panel(panel)
        with stdout_to_stderr():
            if through_server:
                result = run_through_server(
                    trials,
                    seeds,
                    workers=workers,
                    config=config,
                    evaluation=evaluation,
                    first_seed=first_seed,
                )
            else:
                result = run_benchmark(
                    trials,
                    seeds,
                    utility=utility,
                    workers=workers,
                    config=config,
                    evaluation=evaluation,
                    oracle=oracle,
                    first_seed=first_seed,
                    panel=raters_panel,
                    raters_per_trial=raters_per_trial,
                    ray_address=ray_address,
                )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_table(result), result, json_out)
    if plot is not None:
        write_plot(result, plot)


@app.command("experiment-pool")
def experiment_pool(
    files: Annotated[
        list[Path],
        typer.Argument(
            help="`handover experiment --json` files of the same settings on disjoint seeds"
        ),
    ],
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
) -> None:
    """One table over the seeds of several headless-study runs (split runs pooled)."""
    from bench.experiment import pool
    from bench.experiment_table import format_table

    try:
        results = []
        for path in files:
            try:
                results.append(json.loads(path.read_text()))
            except (OSError, json.JSONDecodeError) as exc:
                raise ValueError(f"cannot read {path}: {exc}") from exc
        pooled = pool(results)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_table(pooled), pooled, json_out)


register_server_commands(app, bench_app)


def main() -> None:
    from app.learning.blas import single_threaded_blas

    single_threaded_blas()
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
