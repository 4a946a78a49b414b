"""`python -m legjax.tune --scheme sp`: tune a scheme's gains by gradient descent on the ISE.

Writes into --out DIR (default tune-<scheme>): run.json (the options), checkpoint-*.json every
--checkpoint-every steps, history.csv, gains.json, heldout.csv, heldout_conditions.csv, before_after.png and loss.png.
`--resume DIR` continues from the newest loadable checkpoint; Ctrl-C saves one before exiting.
"""

import contextlib
import shlex
import shutil
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from legjax._cli import (
    UsageError,
    check_out_dir,
    cpu_count,
    fail,
    start_jax,
)
from legjax.checks import InputError
from legjax.tune_args import INNER_DIR, PROG, RUN_FORMAT, options_from_args, options_from_json, options_to_json, parser, read_run
from legjax.tune_console import Progress, Say, add_profile_note, close_profile, finish_profile, phase, start_profile
from legjax.tune_finish import finish

OWN_FILES = ("run.json", "history.csv", "gains.json", "heldout.csv", "heldout_conditions.csv", "heldout_scenarios.csv", "before_after.png", "loss.png",
             "profile.json", "smc/gains.json", "smc/history.csv")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    finally:  # a run that failed or was interrupted stops listening too (its table is not printed)
        close_profile()


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser().parse_args(argv)
    except UsageError as err:
        return fail(PROG, str(err))
    from legjax import cluster

    worker = cluster.enter_worker()
    multi = None
    try:
        multi = cluster.cluster_options(args)
        if args.resume is not None:
            others = [a for a in argv if a.startswith("--") and a.split("=")[0] not in ("--resume", "--quiet", "--profile", "--no-cache", *cluster.CLUSTER_FLAGS)]
            if others:
                raise InputError(f"--resume takes the run's options from its run.json; drop {others}")
            out = Path(args.resume)
            run_info = read_run(out)
            options = options_from_json(run_info["options"])
            run_id = run_info["run_id"]
        else:
            if args.scheme is None:
                raise InputError("the following arguments are required: --scheme (or --resume DIR)")
            options = options_from_args(args)
            out = Path(args.out or f"tune-{options.scheme}")
            if multi is None or multi.process_id == 0:  # in a multi-process run, process 0 owns --out
                check_out_dir(out, args.force)
            run_id = uuid.uuid4().hex
            if multi is not None and options.inner_stage:
                raise InputError("--inner-first runs on one process: tune smc first and pass its gains with --start, or give --inner-first off")
        start_jax(cache=not args.no_cache)
        start_profile(args.profile)
        from legjax.tuning import Tuner

        if multi is not None and not worker:
            from legjax.supervisor import check_then_supervise

            return check_then_supervise(PROG, "legjax.tune", argv, multi, [out], lambda: Tuner(options))
        if multi is not None:
            cluster.initialize(multi)
        with phase("set-up"):
            tuner = Tuner(options)  # checks every option and the bounds before anything compiles
            # and those of the inner loop's stage (--inner-first), which _run tunes first
            inner = Tuner(options.inner_options()) if options.inner_stage and args.resume is None else None
    except InputError as err:
        return _failed(fail(PROG, str(err)), multi is not None and worker)
    if cluster.process_index() != 0:
        return _population_share(tuner)
    say = Say(args.quiet, tuner.notes)
    try:
        with _compile_ahead(args, multi) as ahead:
            try:
                code = _run(tuner, out, run_id, resume=args.resume is not None, force=args.force, say=say, argv=argv, inner=inner, ahead=ahead)
            except KeyboardInterrupt:
                _closing_ahead(ahead)
                raise
            if code == 130:
                _closing_ahead(ahead)
        if ahead is not None:
            add_profile_note(ahead.summary())
        finish_profile(out, code)
        return code
    except InputError as err:  # found at the start of the search (every starting point diverges)
        return _failed(fail(PROG, str(err)), multi is not None)
    except cluster.ClusterError as err:
        print(f"{PROG}: error: {multi.describe() if multi else 'this process'}: {err}", file=sys.stderr, flush=True)
        return _failed(1, True)
    except KeyboardInterrupt:  # outside the steps (set-up, the held-out evaluation): nothing to save
        resumable = (out / "run.json").is_file()
        hint = f"; continue with --resume {out}" if resumable else ""
        print(f"{PROG}: interrupted before the run finished{hint}", file=sys.stderr)
        return 130


def _compile_ahead(args, multi):
    """The run's CompileAhead (legjax.ahead), or a context that yields None: with --no-compile-ahead,
    on one core (the worker would take the core the run computes on) and in a multi-process run."""
    from legjax.ahead import CompileAhead

    if args.no_compile_ahead or multi is not None or cpu_count() < 2:
        return contextlib.nullcontext()
    return CompileAhead()


def _closing_ahead(ahead) -> None:
    """An interrupted run leaves once the worker's current compile ends (XLA cannot stop one): say so."""
    if ahead is not None and ahead.busy:
        print(f"{PROG}: waiting for the program being compiled ahead to finish (seconds; --no-compile-ahead avoids this)",
              file=sys.stderr, flush=True)  # fmt: skip


def _failed(code: int, in_cluster: bool) -> int:
    """code; a failed worker of a multi-process run leaves at once (not through JAX's shutdown
    barrier, which would wait for the others: they stop when its heartbeats do)."""
    if in_cluster:
        from legjax import cluster

        cluster.leave(code)
    return code


def _population_share(tuner) -> int:
    """A process other than 0: score and refine its blocks of the population with process 0, then
    end (process 0 runs the descent and writes every file). Process 0 first says whether this run
    searches a population at all (a resumed run past its start does not)."""
    from legjax import cluster

    try:
        if bool(cluster.broadcast(np.zeros((), dtype=bool))):
            tuner.initial()
    except InputError:  # every start diverges: process 0 says so
        cluster.leave(2)
    except cluster.ClusterError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr, flush=True)
        cluster.leave(1)
    return 0


def _searches_population(tuner, searches: bool) -> None:
    """Process 0 tells the others whether they take part in a population search now."""
    from legjax import cluster

    cluster.broadcast(np.asarray(searches and tuner.options.starts > 1))


def _run(tuner, out: Path, run_id: str, *, resume: bool, force: bool, say: Say, argv: list[str], inner=None, ahead=None) -> int:
    """The run in `out`; `inner`: the Tuner of the cascade's inner loop, tuned first (--inner-first);
    `ahead`: a legjax.ahead.CompileAhead that compiles the later phases' programs meanwhile."""
    from legjax.io import temporaries, write_csv, write_json
    from legjax.tuning import checkpoint

    options = tuner.options
    if resume:
        # A process killed while writing (SIGKILL, power loss) leaves its temporary file beside the
        # output it never replaced; the outputs themselves are whole (atomic renames).
        for stale in temporaries(out):
            stale.unlink()
            say(f"legjax.tune: removed {stale.name}, left by an interrupted write")
        state_json, opt_state, warnings = checkpoint.load_latest(out, run_id, tuner.opt_template)
        for w in warnings:
            say(f"legjax.tune: {w}", always=True)
        _searches_population(tuner, state_json is None)
        if state_json is None:
            say("legjax.tune: no loadable checkpoint; starting from the first step")
            state, opt_state = tuner.initial(say)
        else:
            from legjax.tuning.state import TrainState

            state = TrainState.from_json(state_json)
            tuner.restore(state)
            say(f"legjax.tune: resuming {out} at step {state.step}")
        _submit_ahead(ahead, tuner, 0 if state_json is None else state.step)
    else:
        check_out_dir(out, force)  # again: with --distributed, only now is it known which process is 0
        created = not out.exists()
        out.mkdir(exist_ok=True)
        if force:  # files of an earlier run in this directory must not mix with this one
            for path in checkpoint.checkpoints(out) + [out / name for name in OWN_FILES]:
                path.unlink(missing_ok=True)
        command = " ".join(["python -m legjax.tune"] + [shlex.quote(a) for a in argv])
        if inner is not None:
            if ahead is not None:  # the inner loop's programs after its first, then the cascade's (the same types)
                ahead.submit_all(inner.programs()[1:] + tuner.programs())
            tuner = _inner_stage(tuner, inner, out, say)
            options = tuner.options
            _submit_ahead(ahead, tuner, None)
        else:
            _submit_ahead(ahead, tuner, 0)
        write_json(out / "run.json", {"format": RUN_FORMAT, "run_id": run_id, "command": command, "options": options_to_json(options)})
        _searches_population(tuner, True)
        try:
            with phase("start (population search)"):
                state, opt_state = tuner.initial(say)
        except InputError:  # nothing was tuned: leave the directory as it was, reusable without --force
            (out / "run.json").unlink(missing_ok=True)
            if options.inner_first and options.start == str((out / INNER_DIR / "gains.json").resolve()):
                shutil.rmtree(out / INNER_DIR, ignore_errors=True)  # this call's inner stage
            if created and not any(out.iterdir()):
                out.rmdir()
            raise
    labels = ", ".join(tuner.space.labels)
    what = f"{options.scenario} scenarios (MODEL.md §9)" if options.scenario_varies else f"{options.disturbance} disturbances"
    say(f"legjax.tune: {options.scheme}, tuning {labels} on {options.batch} {what}; "
         f"{options.short_steps} steps at T = {options.short_T:g} s, then up to {options.steps - options.short_steps} at T = {options.T:g} s; "
        f"{options.mode}-mode gradients (the first step of each stage compiles)")  # fmt: skip

    def save():
        checkpoint.save(out, state.step, run_id, state.to_json(), opt_state)
        write_csv(out / "history.csv", state.history)

    progress = Progress(options.steps, say.quiet)
    started = time.perf_counter()
    try:
        while not tuner.done(state):
            with phase(f"steps at T = {tuner.horizon(tuner.stage(state.step)):g} s"):
                state, opt_state, row = tuner.step(state, opt_state)
            progress.update(row, {k: row[f"gain_{k}"] for k in tuner.space.labels})
            if state.step % options.checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        progress.close()
        save()
        print(f"{PROG}: interrupted after step {state.step}; checkpoint saved, continue with --resume {out}", file=sys.stderr)
        return 130
    progress.close()
    save()
    if state.stopped_early:
        say(f"legjax.tune: stopped early at step {state.step}: no improvement for {options.patience} steps")
    return finish(tuner, state, out, time.perf_counter() - started, say)


def _submit_ahead(ahead, tuner, from_step: int | None) -> None:
    """Queue in `ahead` the programs the run needs from step `from_step` on (None: none of the
    steps'), the first one excepted (the run compiles it at once), then the evaluation's; those are
    made in the worker, as they draw the held-out set."""
    if ahead is None:
        return
    if from_step is not None:
        ahead.submit_all(tuner.programs(from_step)[1:])
    from legjax.tuning.evaluation import programs

    ahead.defer(lambda: ahead.submit_all(programs(tuner)))


def _inner_stage(tuner, inner, out: Path, say: Say):
    """--inner-first: tune the cascade's SMC inner loop alone on the same scenarios and loss (`inner`,
    the Tuner of TuneOptions.inner_options), write it to out/smc/, and return the cascade's Tuner
    starting from it, with it as the evaluation's "tuned smc alone" (unless --baseline-smc names another)."""
    import dataclasses

    import jax.numpy as jnp

    from legjax.gains import gains_to_dict
    from legjax.io import write_csv, write_json
    from legjax.tuning import Tuner

    options = tuner.options
    say(f"legjax.tune: the cascade's inner loop first: smc alone, tuning {', '.join(inner.space.labels)} on the same "
        f"{options.batch} training scenarios and loss")  # fmt: skip
    for note in inner.notes:
        say(f"legjax.tune: inner loop: {note}")
    with phase("inner loop (smc) first"):
        state, opt_state = inner.initial(say)
        progress = Progress(inner.options.steps, say.quiet)
        while not inner.done(state):
            state, opt_state, row = inner.step(state, opt_state)
            progress.update(row, {k: row[f"gain_{k}"] for k in inner.space.labels})
        progress.close()
    gains = inner.space.decode(jnp.asarray(state.best_phi), inner.params.gains)
    directory = out / INNER_DIR
    directory.mkdir(exist_ok=True)
    path = directory / "gains.json"
    write_csv(directory / "history.csv", state.history)
    write_json(path, {"scheme": "smc", "gains": gains_to_dict(gains), "structure": {"force_law": inner.config.force_law,
                                                                              "force_reference": inner.config.force_reference,
                                                                              "force_samples": inner.config.force_samples,
                                                                              "command_scaling": inner.config.command_scaling,
                                                                              "force_decoupling": inner.config.force_decoupling},
                      "loss": state.best_loss, "steps_run": state.step, "options": options_to_json(inner.options),
                      "note": f"the inner loop of the {options.scheme} run in {out}, tuned first (--inner-first)"})  # fmt: skip
    say(f"legjax.tune: inner loop tuned in {state.step} steps (loss {state.best_loss:.4g}): "
        + " ".join(f"{k}={v:.4g}" for k, v in inner.space.describe(state.best_phi).items()) + f"; {path}")
    path = str(path.resolve())  # a resumed run or a replay of its record may start elsewhere
    cascade = Tuner(dataclasses.replace(options, start=path, baseline_smc=options.baseline_smc or path))
    for note in cascade.notes[len(tuner.notes):]:  # what the cascade decided on top (its start)
        say(f"legjax.tune: {note}")
    return cascade


if __name__ == "__main__":
    sys.exit(main())
