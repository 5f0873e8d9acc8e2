"""``eha tune``: MNM tuning of the FOPID (thesis sections 5.3 and 5.4.1).

Examples::

    eha tune --case 3 --target healthy --mode offline --restarts 20 --max-iter 500 --workers 2 -o case3.json
    eha tune --case 3 --mode offline -o case3.json          # resumes case3.json if it is unfinished
    eha tune --case 3 --mode online --restarts 6 --max-iter 100 --x0 case3.json -o rig.json
    eha tune show case3.json --plot case3.png
    eha tune apply case3.json --set healthy [--gain-file gains.json] [--no-send]

``--mode online`` runs in this process against the rig's running controller
(``eha up`` or the rig's services): it writes the result file locally and
restores the controller's gains on Ctrl-C.  The ``tuner`` service offers the
same for tools without a terminal (``tuner/cmd/start``).
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from eha.cli.common import fail, target

app = typer.Typer(help="Tune the FOPID with the modified Nelder-Mead search (eq 61).",
                  invoke_without_command=True, no_args_is_help=False)


class _Display:
    """Progress line on stderr and throttled result-file writes at MNM checkpoints."""

    def __init__(self, path: Path, spent: float, every_s: float = 2.0) -> None:
        self.path, self.spent, self.every_s = path, spent, every_s
        self.t0 = self.last = time.monotonic()

    def elapsed(self) -> float:
        return self.spent + time.monotonic() - self.t0

    def __call__(self, progress) -> None:
        now = time.monotonic()
        if now - self.last < self.every_s:
            return
        self.last = now
        from eha.tuning.results import save_result

        save_result(self.path, progress.result().model_copy(update={"elapsed_s": self.elapsed()}))
        best = "-" if progress.f_best is None else f"{progress.f_best:.5g}"
        typer.echo(f"\rrestart {progress.run}/{progress.restarts}  evaluations {progress.nfev}  best OF {best}"
                   f"  {now - self.t0:.0f} s   ", err=True, nl=False)


@app.callback()
def tune(
    ctx: typer.Context,
    case: int = typer.Option(3, "--case", min=1, max=3, help="weights of Table 5.1: 1, 2 or 3"),
    target_: str = typer.Option("healthy", "--target", help="healthy or leakage:<L/min> (e.g. leakage:7)"),
    mode: str = typer.Option("offline", "--mode", help="offline (simulation) or online (running controller)"),
    restarts: int = typer.Option(20, "--restarts", min=1, help="R (Table 5.1: sim 20, exp 6)"),
    max_iter: int = typer.Option(500, "--max-iter", min=1, help="N_max (Table 5.1: sim 500, exp 100)"),
    seed: int = typer.Option(0, "--seed", help="MNM seed"),
    workers: int = typer.Option(1, "--workers", min=1, help="processes for offline batches"),
    profile: str = typer.Option("dig-and-dump", "--profile", help="reference profile name or CSV"),
    max_fev: int = typer.Option(None, "--max-fev", min=1, help="evaluation budget of this call"),
    x0: Path = typer.Option(None, "--x0", help="start at the best point of this result file"),
    apply: bool = typer.Option(False, "--apply", help="online: leave the best gains on the controller"),
    output: Path = typer.Option(None, "-o", "--output", help="result file (resumed if unfinished)"),
) -> None:
    """Run (or resume) a tuning and write its result file."""
    if ctx.invoked_subcommand is not None:
        return
    from eha.tuning.objective import ObjectiveConfig, vector_from_params
    from eha.tuning.offline import tune_offline
    from eha.tuning.results import best_params, load_result, runs_table, save_result

    if output is None:
        fail("give the result file with -o RESULT.json")
    if mode not in ("offline", "online"):
        raise typer.BadParameter("must be offline or online", param_hint="--mode")
    try:
        config = ObjectiveConfig(case=case, target=target_, profile=profile)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--target/--profile") from exc
    resume = None
    if output.exists():
        resume = load_result(output)
        if resume.done:
            typer.echo(f"{output} is complete ({resume.stop_reason}); `eha tune show {output}`")
            return
        if resume.mode != mode:
            fail(f"{output} holds a {resume.mode} tuning; choose another file")
        if resume.objective != config:
            o = resume.objective
            fail(f"{output} holds case {o.case}, target {o.target}, profile {o.profile}; "
                 "resume with those settings or choose another file")
        typer.echo(f"resuming {output} at {resume.state.nfev} evaluations", err=True)
    start = list(vector_from_params(best_params(load_result(x0))[0])) if x0 is not None else None
    display = _Display(output, resume.elapsed_s if resume else 0.0)
    try:
        if mode == "offline":
            res = tune_offline(config, restarts=restarts, max_iter=max_iter, seed=seed, workers=workers,
                               max_fev=max_fev, x0=start, resume=resume, on_checkpoint=display)
        else:
            res = _online(ctx, config, restarts, max_iter, seed, max_fev, start, resume, apply, display)
    except KeyboardInterrupt:
        typer.echo(f"\ninterrupted; resume with the same command (last checkpoint in {output})", err=True)
        raise typer.Exit(130)
    res = res.model_copy(update={"elapsed_s": display.elapsed()})
    save_result(output, res)
    typer.echo("", err=True)
    typer.echo(runs_table(res))
    typer.echo(f"{res.state.nfev} evaluations in {display.elapsed() - display.spent:.1f} s; "
               f"{'finished: ' + res.stop_reason if res.done else 'budget reached: resumable'}; wrote {output}")


def _online(ctx, config, restarts, max_iter, seed, max_fev, start, resume, apply, display):
    from eha.client import Unreachable, open_client
    from eha.tuning.online import ExperimentAborted, tune_online

    tgt = target(ctx)
    try:
        with open_client(tgt.zenoh()) as session:
            return tune_online(session, tgt.keys, config, restarts=restarts, max_iter=max_iter, seed=seed,
                               resume=resume, apply_best=apply, max_fev=max_fev, x0=start,
                               on_checkpoint=display)
    except (Unreachable, ExperimentAborted, TimeoutError) as exc:
        fail(f"online tuning stopped, controller gains restored: {exc}")


@app.command()
def show(
    result: Path = typer.Argument(..., exists=True, dir_okay=False, help="result file"),
    plot: Path = typer.Option(None, "--plot", help="write the OF-over-(mu, lam) scatter (PNG)"),
) -> None:
    """Print the table of runs (Table 5.5 layout) and optionally plot OF over (mu, lam) (Fig 5.2)."""
    from eha.tuning.results import load_result, plot_of_mu_lam, runs_table

    res = load_result(result)
    typer.echo(runs_table(res))
    typer.echo(f"{res.state.nfev} evaluations, {res.elapsed_s:.1f} s, "
               f"{'finished: ' + res.stop_reason if res.done else 'resumable'}")
    if plot is not None:
        typer.echo(f"wrote {plot_of_mu_lam(res, plot)}")


@app.command("apply")
def apply_cmd(
    ctx: typer.Context,
    result: Path = typer.Argument(..., exists=True, dir_okay=False, help="result file"),
    set_: str = typer.Option("healthy", "--set", help="healthy or faulty"),
    gain_file: Path = typer.Option(None, "--gain-file", help="also write/merge this gain-set file (.json)"),
    send: bool = typer.Option(True, "--send/--no-send", help="load the gains into the running controller"),
) -> None:
    """Load the best gains into the controller (control/cmd/gains) and/or a gain-set file."""
    if set_ not in ("healthy", "faulty"):
        raise typer.BadParameter("must be healthy or faulty", param_hint="--set")
    from eha.control.gains import load_gain_set, save_gain_set
    from eha.tuning.results import best_params, gain_set_from_result, load_result

    res = load_result(result)
    params, of = best_params(res)
    if gain_file is not None:
        gs = gain_set_from_result(res, set_)
        if gain_file.exists():
            old = load_gain_set(gain_file)
            gs = old.model_copy(update={"sets": {**old.sets, **gs.sets}, "meta": {**old.meta, set_: gs.meta}})
        try:
            save_gain_set(gain_file, gs)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--gain-file") from exc
        typer.echo(f"wrote {set_} = {params.model_dump()} (OF {of:.5g}) to {gain_file}")
    if send:
        from eha.client import Unreachable, open_client, request

        tgt = target(ctx)
        try:
            with open_client(tgt.zenoh()) as session:
                ack = request(session, tgt.keys.command("control", "gains"), {"set": set_, **params.model_dump()})
        except (Unreachable, TimeoutError) as exc:
            fail(str(exc))
        if not ack.ok:
            fail(f"controller refused: {ack.message}")
        typer.echo(f"controller: {ack.message}; {set_} = {ack.state.get(set_)}")
