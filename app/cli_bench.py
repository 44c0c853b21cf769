"""`handover bench ...`: the benchmarks that print measured figures (bench/), one typer
command each, a thin adapter (parse the options, run the benchmark, print its table and
write its JSON). The server's benchmarks (`bench server`, `bench station`) are in
app/cli_server.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from app.cli_common import RayAddress, RayFlag, ray_address_of, report
from sim.world import stdout_to_stderr

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks that print measured figures.")


@bench_app.command("sim")
def bench_sim(
    trials: Annotated[int, typer.Option(help="trials per measurement")] = 6,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    profile: Annotated[
        bool,
        typer.Option(
            "--profile",
            help="where a trial's time goes, section by section, beside the physics floor",
        ),
    ] = False,
) -> None:
    """Wall seconds per simulated second on one core; trials/s with 1 and 2 processes."""
    from bench.sim_speed import format_profile, format_table, run_benchmark, run_profile

    try:
        with stdout_to_stderr():
            figures = run_profile(trials) if profile else run_benchmark(trials)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report((format_profile if profile else format_table)(figures), figures, json_out)


@bench_app.command("outcomes")
def bench_outcomes(
    seeds: Annotated[int, typer.Option(help="seeds per context")] = 8,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
) -> None:
    """The initial policy's handover outcomes beside the real robot's ranges."""
    from bench.outcomes import format_outcomes, run_outcomes

    with stdout_to_stderr():
        figures = run_outcomes(seeds)
    report(format_outcomes(figures), figures, json_out)


# Both world benchmarks can run with the optional fingers (sim/trial.py TrialConfig).
FingerGearOption = Annotated[
    bool,
    typer.Option(
        "--finger-gear",
        help="fingers a pull cannot push open (TrialConfig.finger_gear; docs/world.md)",
    ),
]


@bench_app.command("fidelity")
def bench_fidelity(
    seeds: Annotated[int, typer.Option(help="simulated people per context")] = 8,
    oracle: Annotated[
        Path | None,
        typer.Option(
            help="an `handover experiment --oracle --json` file: print the adaptation it learned"
        ),
    ] = None,
    workers: Annotated[int, typer.Option(help="simulation worker processes")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    finger_gear: FingerGearOption = False,
    refit_rater: Annotated[
        bool,
        typer.Option(
            "--refit-rater",
            help="score with the synthetic rater refitted on this world first (bench rater-fit)",
        ),
    ] = False,
) -> None:
    """The simulated world beside the paper: contact times, the disliked static controller,
    x stiffness and finger slope swept at a static and a dynamic context."""
    from bench.fidelity import format_fidelity, run_fidelity

    try:
        with stdout_to_stderr():
            figures = run_fidelity(
                seeds,
                workers=workers,
                oracle=oracle,
                finger_gear=finger_gear,
                refit_rater=refit_rater,
            )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_fidelity(figures), figures, json_out)


@bench_app.command("rater-fit")
def bench_rater_fit(
    workers: Annotated[int, typer.Option(help="simulation worker processes")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    finger_gear: FingerGearOption = False,
) -> None:
    """Refit the synthetic rater's base and force, time and jerk weights to the paper's 6.8
    and real people's rank correlations; print the fit and a check on other trials."""
    from bench.rater_fit import format_rater_fit, run_rater_fit

    with stdout_to_stderr():
        figures = run_rater_fit(workers=workers, finger_gear=finger_gear)
    report(format_rater_fit(figures), figures, json_out)


@bench_app.command("sweep")
def bench_sweep(
    param: Annotated[str, typer.Option(help="the parameter to vary (sim/params.py's name)")],
    values: Annotated[str, typer.Option(help="its values, comma-separated")],
    contexts: Annotated[
        str,
        typer.Option(
            help="approach speeds in m/s, comma-separated (default: the authors' four levels)"
        ),
    ] = "0.11,0.27,0.42,0.58",
    seeds: Annotated[int, typer.Option(help="simulated people per (context, value)")] = 6,
    utility: Annotated[
        str | None,
        typer.Option(
            help="the rater's ground truth as path/file.py:function (default: raters.py's)"
        ),
    ] = None,
    workers: Annotated[int, typer.Option(help="simulation worker processes")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    on_ray: RayFlag = False,
    ray_address: RayAddress = None,
) -> None:
    """One parameter swept at the initial mean: the rater's true utility per context."""
    from bench.sweep import format_sweep, run_sweep

    try:
        numbers = [float(v) for v in values.split(",")]
        speeds = [float(c) for c in contexts.split(",")]
    except ValueError as exc:
        raise typer.BadParameter(f"values and contexts are comma-separated numbers: {exc}") from exc
    try:
        with stdout_to_stderr():
            figures = run_sweep(
                param,
                numbers,
                speeds,
                seeds,
                utility=utility,
                workers=workers,
                ray_address=ray_address_of(on_ray, ray_address),
            )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_sweep(figures), figures, json_out)


@bench_app.command("refit")
def bench_refit(
    trials: Annotated[int, typer.Option(help="trials in the session")] = 300,
    restarts: Annotated[int, typer.Option(help="random restarts beside the warm start")] = 0,
    repeats: Annotated[int, typer.Option(help="timed refits (median)")] = 3,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    plot: Annotated[
        Path | None,
        typer.Option(
            help="also time a quarter, half and three quarters of --trials and draw the time "
            "against the session's size to this PNG"
        ),
    ] = None,
) -> None:
    """Time one refit: evidence fit of the reward GP, MAP and a C-REPS update."""
    from bench.refit import format_table, run_benchmark

    sizes = None if plot is None else sorted({max(3, trials * k // 4) for k in (1, 2, 3, 4)})
    try:
        figures = run_benchmark(trials, repeats=repeats, restarts=restarts, sizes=sizes)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_table(figures), figures, json_out)
    if plot is not None:
        from bench.plots import refit_plot

        refit_plot(figures, plot)


@bench_app.command("crash")
def bench_crash(
    kills: Annotated[int, typer.Option(min=1, help="SIGKILLs (load, start-up, refit in turn)")] = 6,
    raters: Annotated[int, typer.Option(min=1, max=50, help="raters answering at once")] = 32,
    batch_size: Annotated[int, typer.Option(min=2, help="trials per batch (refit after)")] = 4,
    workers: Annotated[int, typer.Option(min=1, help="trial processes of the server")] = 2,
    seed: Annotated[int, typer.Option(help="seed of the kill moments and the answers")] = 0,
    retry: Annotated[
        bool, typer.Option(help="send an answer that got no response again, same client_id")
    ] = True,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
) -> None:
    """SIGKILL a real `handover serve` under rating load, in start-up and in refits; then
    every acknowledged answer must be in its database once. Exits 1 on a loss, a duplicate,
    a restart that failed or another failed check (bench/crash.py)."""
    from bench.crash import failed, format_table, run_crash

    figures = run_crash(
        kills, raters=raters, workers=workers, batch_size=batch_size, seed=seed, retry=retry
    )
    report(format_table(figures), figures, json_out)
    if failed(figures):
        raise typer.Exit(1)


@bench_app.command("reward-models")
def bench_reward_models(
    seeds: Annotated[int, typer.Option(help="study seeds (each: the 40 initial trials)")] = 5,
    held_out: Annotated[int, typer.Option(help="held-out samples of the initial policy")] = 150,
    people: Annotated[int, typer.Option(help="simulated people per held-out sample")] = 4,
    variants: Annotated[str, typer.Option(help="comma-separated model names, or 'all'")] = "all",
    workers: Annotated[int, typer.Option(help="simulation worker processes")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    plot: Annotated[Path | None, typer.Option(help="also draw the per-seed figures here")] = None,
    on_ray: RayFlag = False,
    ray_address: RayAddress = None,
) -> None:
    """Which reward model ranks the policy's samples best (the handover simulator)."""
    from bench.reward_models import format_table, run_benchmark

    names = None if variants == "all" else [v.strip() for v in variants.split(",")]
    try:
        with stdout_to_stderr():
            figures = run_benchmark(
                seeds,
                held_out=held_out,
                people=people,
                variants=names,
                workers=workers,
                ray_address=ray_address_of(on_ray, ray_address),
            )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_table(figures), figures, json_out)
    if plot is not None:
        from bench.plots import reward_models_plot

        reward_models_plot(figures, plot)


@bench_app.command("human-feedback")
def bench_human_feedback(
    data: Annotated[Path, typer.Option(help="folder of the study's subject files (*.json)")],
    fold_every: Annotated[int, typer.Option(help="hold out every k-th rated trial")] = 1,
    restarts: Annotated[int, typer.Option(help="evidence-fit restarts per fold")] = 0,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    plot: Annotated[Path | None, typer.Option(help="also draw the figures to this PNG")] = None,
) -> None:
    """Leave-one-trial-out prediction of real people's ratings and direct choices."""
    from bench.human_feedback import format_table, run_benchmark

    try:
        result = run_benchmark(data, fold_every=fold_every, restarts=restarts)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_table(result), result, json_out)
    if plot is not None:
        from bench.plots import human_feedback_plot

        human_feedback_plot(result, plot)


@bench_app.command("scale")
def bench_scale(
    trials: Annotated[int, typer.Option(help="trials per seed of the study")] = 60,
    seeds: Annotated[int, typer.Option(help="seeds of the study")] = 4,
    eval_seeds: Annotated[int, typer.Option(help="evaluation seeds per context")] = 1,
    tasks: Annotated[int, typer.Option(help="simulations timed for Ray's cost per task")] = 40,
    server_trials: Annotated[
        int, typer.Option(help="trials of the server's session, on each pool")
    ] = 16,
    server_rounds: Annotated[int, typer.Option(help="rounds of the four servers")] = 3,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
) -> None:
    """The headless study and a server session on local Rays of 1 and 2 CPUs, and Ray's
    cost per task and per trial."""
    from bench.scale import format_scale, run_scale

    try:
        with stdout_to_stderr():
            figures = run_scale(
                trials,
                seeds,
                eval_seeds=eval_seeds,
                tasks=tasks,
                server_trials=server_trials,
                server_rounds=server_rounds,
            )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_scale(figures), figures, json_out)


@bench_app.command("toy-cannon")
def bench_toy_cannon(
    seeds: Annotated[int, typer.Option(help="seeds per setting (the authors used 15)")] = 15,
    settings: Annotated[str, typer.Option(help="comma-separated setting names, or 'all'")] = "all",
    workers: Annotated[int, typer.Option(help="worker processes")] = 2,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
    plot: Annotated[Path | None, typer.Option(help="also draw the curves to this PNG")] = None,
    on_ray: RayFlag = False,
    ray_address: RayAddress = None,
) -> None:
    """The authors' toy task, every setting of their table plus the oracle and ours."""
    from app.learning.toy_settings import SETTINGS
    from bench.toy_cannon import format_table, run_benchmark

    names = list(SETTINGS) if settings == "all" else [s.strip() for s in settings.split(",")]
    try:
        result = run_benchmark(
            names, seeds=seeds, workers=workers, ray_address=ray_address_of(on_ray, ray_address)
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    report(format_table(result), result, json_out)
    if plot is not None:
        from bench.plots import toy_cannon_plot

        toy_cannon_plot(result, plot)


@bench_app.command("fuzz")
def bench_fuzz(
    cases: Annotated[int, typer.Option(min=1, help="requests to send in all (at least)")] = 20_000,
    seed: Annotated[int, typer.Option(help="Hypothesis's seed (top-up rounds add 1 each)")] = 0,
    workers: Annotated[int, typer.Option(min=1, help="trial processes of the server")] = 1,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write JSON here")] = None,
) -> None:
    """schemathesis against a real `handover serve`: coverage, fuzzing and stateful phases
    with the admin's and a rater's token; exits 1 on any 5xx, schema violation or outage."""
    from bench.fuzz import format_table, run_benchmark

    figures = run_benchmark(cases, seed=seed, workers=workers)
    report(format_table(figures), figures, json_out)
    if not figures["clean"]:
        raise typer.Exit(1)
