"""`python -m legjax.tune --scheme sp`: tune a scheme's gains by gradient descent on the ISE.

Writes into --out DIR (default tune-<scheme>): run.json (the options), checkpoint-*.json every
--checkpoint-every steps, history.csv, gains.json, heldout.csv, heldout_conditions.csv, before_after.png and loss.png.
`--resume DIR` continues from the newest loadable checkpoint; Ctrl-C saves one before exiting.
"""

import contextlib
import json
import platform
import shlex
import shutil
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from legjax._cli import (
    ArgumentParser,
    UsageError,
    add_force_sensor_arguments,
    add_saturation_argument,
    add_scenario_arguments,
    announce_float64,
    check_out_dir,
    cpu_count,
    fail,
    add_cache_argument,
    start_jax,
)

PROG = "python -m legjax.tune"
OWN_FILES = ("run.json", "history.csv", "gains.json", "heldout.csv", "heldout_conditions.csv", "heldout_scenarios.csv", "before_after.png", "loss.png",
             "profile.json", "smc/gains.json", "smc/history.csv")  # fmt: skip
INNER_DIR = "smc"  # --inner-first: the cascade's inner loop, tuned first (its gains.json and history.csv)
_PROFILE = None  # the run's legjax.profiling.RunProfile under --profile


def _phase(name: str):
    """A phase of the run in --profile's table (nothing without --profile)."""
    return _PROFILE.phase(name) if _PROFILE is not None else contextlib.nullcontext()
RUN_FORMAT = "legjax-tune-run/1"


def _parser() -> ArgumentParser:
    from legjax.config import SCHEMES
    from legjax.controllers.smith_predictor import PREDICTORS
    from legjax.disturbance import DISTURBANCES

    p = ArgumentParser(prog=PROG, description="Tune a control scheme's gains by exact gradients of the integral square error.")
    p.add_argument("--scheme", choices=SCHEMES, help="control scheme to tune")
    p.add_argument("--tune", default=None, help="comma-separated gains to tune (default: the scheme's whole set)")
    p.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI", help="override a gain's bounds (repeatable)")
    p.add_argument("--disturbance", default="uniform", choices=DISTURBANCES, help="training and held-out disturbance (default uniform)")
    p.add_argument("--delay", type=float, default=None, help="sensor delay in s (default: the scheme's, 2 for ladrc4/sp)")
    add_saturation_argument(p)
    p.add_argument("--predictor", default=None, choices=PREDICTORS, help="Smith predictor for sp (default: model for sp)")
    p.add_argument("--mismatch", type=float, default=None, help="train on true plants with each p_i scaled by U(1−m, 1+m), m < 0.238 (default 0.2 for sp, else 0)")
    p.add_argument("--delay-mismatch", type=float, default=None, help="train with each rollout's true sensor delay D·U(1−δ, 1+δ), the predictor keeping D (default 0)")
    p.add_argument("--T", type=float, default=30.0, help="full horizon in s (default 30)")
    p.add_argument("--dt", type=float, default=0.001, help="step in s (default 0.001)")
    p.add_argument("--seed", type=int, default=0, help="seed: training seeds 1000·seed + 0…batch−1, held-out 1000·seed + 500…")
    p.add_argument("--batch", type=int, default=None, help="training rollouts per step (default 8 for sp, else 4)")
    p.add_argument("--test", type=int, default=None, help="held-out disturbances or scenarios (default 256 for sp, else 16)")
    p.add_argument("--steps", type=int, default=None, help="optimiser steps in all (default 50 for sp, else 80)")
    p.add_argument("--short-T", type=float, default=10.0, help="horizon of the first stage in s (default 10)")
    p.add_argument("--short-steps", type=int, default=None, help="steps on the short horizon first (default 35 for sp, else 40; 0 to skip)")
    p.add_argument("--lr", type=float, default=0.05, help="Adam learning rate on the log-gains (default 0.05)")
    p.add_argument("--clip", type=float, default=1.0, help="global gradient-norm clip (default 1)")
    p.add_argument("--patience", type=int, default=None, help="early stopping patience in full-horizon steps (default 8 for sp, else 15)")
    p.add_argument("--mode", default=None, choices=("reverse", "forward"),
                   help="gradient mode (default forward: faster for the default gains, memory independent of T; reverse for rhmpc)")
    p.add_argument("--weights", default=None, help="weights of ISE_θ1, ISE_f, the torque penalty and (optional 4th) the settled ISE_θ1 "
                   "(default 0.25,1,1,1 for sp, else 1,1,1)")
    add_scenario_arguments(p, defaults="tune's sp defaults: --scenario realistic --z0-mode bumpless --force-law integral; "
                                        "--outer-feedback is evaluated as an ablation, not tuned")  # fmt: skip
    p.add_argument("--baseline-smc", default=None, metavar="GAINS.json",
                   help="tuned smc gains to set beside the result in the scenario evaluation (the ablation 'SMC alone')")
    p.add_argument("--no-adversary", action="store_true", help="skip the gradient search for the worst scenario")
    p.add_argument("--start", default=None, metavar="GAINS.json",
                   help="start the search from a gains file: this scheme's, or for ladrc/ladrc4/sp an smc file (the inner loop tuned first)")
    p.add_argument("--reference-feedforward", default=None, choices=("on", "off"),
                   help="tune the LADRC's reference feedforward k_rf, its control law's tracking form (ladrc, ladrc4, sp; default on for sp, "
                        "off otherwise)")
    p.add_argument("--inner-first", default=None, choices=("on", "off"),
                   help="a cascade (ladrc, ladrc4, sp): tune its SMC inner loop alone first, on the same scenarios and loss, and start "
                        "from it; it is also the evaluation's 'tuned smc alone' (default on for sp; off with --start)")
    p.add_argument("--order", type=int, default=None, help="LESO order N of ladrc/ladrc4/sp (default 2 for ladrc and sp, 4 for ladrc4)")
    p.add_argument("--aggregate", default="mean", help="loss over the training rollouts: 'mean' or 'cvar:α', the mean of the worst α fraction (default mean)")
    p.add_argument("--starts", type=int, default=None, help="multi-start population size around Table 2 (default 64; 1: Table 2 alone)")
    p.add_argument("--keep", type=int, default=None, help="population members refined by gradient (default 4)")
    p.add_argument("--spread", type=float, default=None, help="population spread of the log-space gains, in decades (default 1)")
    p.add_argument("--population-steps", type=int, default=None, help="Adam steps for each refined member (default 20)")
    add_force_sensor_arguments(p, default=None, default_text="lowpass for sp, else ideal")
    p.add_argument("--no-conditions", action="store_true", help="skip the held-out table under mismatch, delay mismatch and the other force sensor")
    p.add_argument("--checkpoint-every", type=int, default=10, help="steps between checkpoints (default 10)")
    p.add_argument("--out", default=None, help="output directory (default tune-<scheme>)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out directory")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the interrupted run in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--profile", action="store_true",
                   help="print where the run's time went: each phase's wall time and every program compiled (also in profile.json)")
    add_cache_argument(p)
    p.add_argument("--no-compile-ahead", action="store_true",
                   help="compile each program when the run first needs it, instead of compiling the later phases' programs on a "
                        "second thread while the run computes (legjax.ahead; on by default where there are 2 or more cores)")  # fmt: skip
    from legjax.cluster import add_cluster_arguments

    add_cluster_arguments(p)  # the population's scoring and refinement, shared out over the processes
    return p


def _options_from_args(args):
    from legjax.tuning import TuneOptions

    weights = None
    if args.weights is not None:
        try:
            weights = tuple(float(w) for w in args.weights.split(","))
        except ValueError:
            raise ValueError(f"--weights {args.weights!r} must be three or four comma-separated numbers") from None
        if len(weights) not in (3, 4):
            raise ValueError(f"--weights {args.weights!r} must be three or four comma-separated numbers")
    from legjax.scenarios import parse_knob

    if args.outer_feedback is not None:
        raise ValueError("--outer-feedback is not tuned: the run evaluates the cut beside the result (the ablation); "
                         "use it with simulate or mc")  # fmt: skip
    knobs = tuple(parse_knob(item) for item in args.knob)
    # The tuner's force sensing is --force-sensor's (one option for training and evaluation); a
    # force_sensor knob says the same thing.
    sensor_knobs = [value for name, value in knobs if name == "force_sensor"]
    if sensor_knobs:
        from legjax.config import FORCE_SENSORS

        if sensor_knobs[-1] not in FORCE_SENSORS or (args.force_sensor is not None and args.force_sensor != sensor_knobs[-1]):
            raise ValueError(f"--knob force_sensor={sensor_knobs[-1]!r} must be one of {list(FORCE_SENSORS)} and agree with --force-sensor")
        args.force_sensor = sensor_knobs[-1]
        knobs = tuple(k for k in knobs if k[0] != "force_sensor")
    bounds = []
    for item in args.bound:
        try:
            name, rng = item.split("=")
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ValueError(f"--bound {item!r} must read NAME=LO:HI") from None
        bounds.append((name, lo, hi))
    population = {"--keep": args.keep, "--spread": args.spread, "--population-steps": args.population_steps}
    if args.starts == 1 and any(v is not None for v in population.values()):
        given = [k for k, v in population.items() if v is not None]
        raise ValueError(f"{', '.join(given)} shape the population search, which --starts 1 turns off")
    options = TuneOptions.recommended(
        args.scheme, tune=tuple(n for n in args.tune.split(",") if n) if args.tune is not None else None,
        bounds=tuple(bounds), disturbance=args.disturbance, delay=args.delay, saturation=args.saturation,
        predictor=args.predictor, T=args.T, dt=args.dt, seed=args.seed, batch=args.batch, test=args.test,
        steps=args.steps, short_T=args.short_T, short_steps=args.short_steps, lr=args.lr, clip=args.clip,
        patience=args.patience, mode=args.mode, weights=weights, checkpoint_every=args.checkpoint_every,
        mismatch=args.mismatch, delay_mismatch=args.delay_mismatch, order=args.order, aggregate=args.aggregate, starts=args.starts, keep=args.keep,
        spread=args.spread, population_steps=args.population_steps, force_sensor=args.force_sensor,
        force_bandwidth=args.force_bandwidth, conditions=not args.no_conditions, scenario=args.scenario,
        knobs=knobs or None, z0_mode=args.z0_mode, force_law=args.force_law, baseline_smc=args.baseline_smc,
        smith_filter=None if args.smith_filter is None else args.smith_filter == "on", start=args.start,
        reference_feedforward=None if args.reference_feedforward is None else args.reference_feedforward == "on",
        inner_first=_inner_first(args),
        adversary=False if args.no_adversary else None,
    )  # fmt: skip
    return options


def _inner_first(args) -> bool | None:
    """--inner-first (None: the scheme's default); --start is a start of the user's own, which the
    inner loop tuned first would replace."""
    if args.start is not None:
        if args.inner_first == "on":
            raise ValueError("--inner-first on tunes the start itself; give it or --start, not both")
        return False
    return None if args.inner_first is None else args.inner_first == "on"


def _options_to_json(options) -> dict:
    import dataclasses

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(options).items()}


def _options_from_json(data: dict):
    from legjax.tuning import TuneOptions

    return TuneOptions.from_json(data)


def _read_run(directory: Path) -> dict:
    path = directory / "run.json"
    if not directory.is_dir():
        raise ValueError(f"--resume {str(directory)!r} is not a directory")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"--resume {str(directory)!r} holds no readable run.json: {err}") from None
    if not isinstance(data, dict) or data.get("format") != RUN_FORMAT or "options" not in data or "run_id" not in data:
        raise ValueError(f"--resume {str(directory)!r} is not a legjax tuning run (run.json has another format)")
    return data


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("legjax", "jax", "jaxlib", "optax", "numpy", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


class _Progress:
    def __init__(self, total: int, quiet: bool):
        self.total, self.quiet = total, quiet
        self.tty = sys.stderr.isatty()

    def update(self, row: dict, gains: dict) -> None:
        if self.quiet:
            return
        done = row["step"] + 1
        width = 20
        bar = "#" * round(width * done / self.total) + "." * (width - round(width * done / self.total))
        gains_text = " ".join(f"{k}={v:.4g}" for k, v in gains.items())
        flag = "" if row["status"] == "ok" else f" [{row['status']}]"
        line = (f"[{bar}] {done}/{self.total} T={row['T']:g}s loss {row['loss']:.5g} |g| {row['grad_norm']:.3g} "
                f"({row['seconds']:.1f} s){flag} | {gains_text}")  # fmt: skip
        print(("\r" + line + "\033[K") if self.tty else line, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self):
        if self.tty and not self.quiet:
            print(file=sys.stderr)


class _Say:
    """The run's lines on stderr (with --quiet only those said with always=True).

    The float64 notice and the tuner's notes wait for the first line about the work: the last
    check of the input, that the start does not diverge on every training rollout, needs the
    baseline's rollouts (`Tuner.initial`), and input refused there must be one error line too.
    """

    def __init__(self, quiet: bool, notes: list[str]):
        self.quiet = quiet
        self._pending = [f"legjax.tune: {note}" for note in notes]
        self._started = False

    def __call__(self, text: str, always: bool = False) -> None:
        if self.quiet and not always:
            return
        self.start()
        print(text, file=sys.stderr, flush=True)

    def start(self) -> None:
        if self._started or self.quiet:
            return
        self._started = True
        announce_float64()
        for line in self._pending:
            print(line, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    finally:  # a run that failed or was interrupted stops listening too (its table is not printed)
        _close_profile()


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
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
                raise ValueError(f"--resume takes the run's options from its run.json; drop {others}")
            out = Path(args.resume)
            run_info = _read_run(out)
            options = _options_from_json(run_info["options"])
            run_id = run_info["run_id"]
        else:
            if args.scheme is None:
                raise ValueError("the following arguments are required: --scheme (or --resume DIR)")
            options = _options_from_args(args)
            out = Path(args.out or f"tune-{options.scheme}")
            if multi is None or multi.process_id == 0:  # in a multi-process run, process 0 owns --out
                check_out_dir(out, args.force)
            run_id = uuid.uuid4().hex
            if multi is not None and options.inner_stage:
                raise ValueError("--inner-first runs on one process: tune smc first and pass its gains with --start, or give --inner-first off")
        start_jax(cache=not args.no_cache)
        _start_profile(args.profile)
        from legjax.tuning import Tuner

        if multi is not None and not worker:
            return cluster.check_then_supervise(PROG, "legjax.tune", argv, multi, [out], lambda: Tuner(options))
        if multi is not None:
            cluster.initialize(multi)
        with _phase("set-up"):
            tuner = Tuner(options)  # checks every option and the bounds before anything compiles
            # and those of the inner loop's stage (--inner-first), which _run tunes first
            inner = Tuner(options.inner_options()) if options.inner_stage and args.resume is None else None
    except ValueError as err:
        return _failed(fail(PROG, str(err)), multi is not None and worker)
    if cluster.process_index() != 0:
        return _population_share(tuner)
    say = _Say(args.quiet, tuner.notes)
    try:
        with _compile_ahead(args, multi) as ahead:
            try:
                code = _run(tuner, out, run_id, resume=args.resume is not None, force=args.force, say=say, argv=argv, inner=inner, ahead=ahead)
            except KeyboardInterrupt:
                _closing_ahead(ahead)
                raise
            if code == 130:
                _closing_ahead(ahead)
        if ahead is not None and _PROFILE is not None:
            _PROFILE.notes.append(ahead.summary())
        _finish_profile(out, code)
        return code
    except ValueError as err:  # found at the start of the search (every starting point diverges)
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


def _start_profile(enabled: bool) -> None:
    global _PROFILE
    _PROFILE = None
    if enabled:
        from legjax.profiling import RunProfile

        _PROFILE = RunProfile().__enter__()


def _close_profile() -> None:
    global _PROFILE
    if _PROFILE is not None:
        _PROFILE.__exit__(None, None, None)
        _PROFILE = None


def _finish_profile(out: Path, code: int) -> None:
    """--profile: the table on stderr and profile.json beside the run's other files."""
    global _PROFILE
    if _PROFILE is None:
        return
    profile, _PROFILE = _PROFILE, None
    profile.__exit__(None, None, None)
    print(profile.table(), file=sys.stderr, flush=True)
    if code == 0:
        from legjax.io import write_json

        write_json(out / "profile.json", profile.to_json())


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
    except ValueError:  # every start diverges: process 0 says so
        cluster.leave(2)
    except cluster.ClusterError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr, flush=True)
        cluster.leave(1)
    return 0


def _searches_population(tuner, searches: bool) -> None:
    """Process 0 tells the others whether they take part in a population search now."""
    from legjax import cluster

    cluster.broadcast(np.asarray(searches and tuner.options.starts > 1))


def _run(tuner, out: Path, run_id: str, *, resume: bool, force: bool, say: _Say, argv: list[str], inner=None, ahead=None) -> int:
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
            from legjax.tuning.optimize import TrainState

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
        write_json(out / "run.json", {"format": RUN_FORMAT, "run_id": run_id, "command": command, "options": _options_to_json(options)})
        _searches_population(tuner, True)
        try:
            with _phase("start (population search)"):
                state, opt_state = tuner.initial(say)
        except ValueError:  # nothing was tuned: leave the directory as it was, reusable without --force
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

    progress = _Progress(options.steps, say.quiet)
    started = time.perf_counter()
    try:
        while not tuner.done(state):
            with _phase(f"steps at T = {tuner.horizon(tuner.stage(state.step)):g} s"):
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
    return _finish(tuner, state, out, time.perf_counter() - started, say)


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


def _inner_stage(tuner, inner, out: Path, say: _Say):
    """--inner-first: tune the cascade's SMC inner loop alone on the same scenarios and loss (`inner`,
    the Tuner of TuneOptions.inner_options), write it to out/smc/, and return the cascade's Tuner
    starting from it, with it as the evaluation's "tuned smc alone" (unless --baseline-smc names another)."""
    import dataclasses

    import jax.numpy as jnp

    from legjax.config import gains_to_dict
    from legjax.io import write_csv, write_json
    from legjax.tuning import Tuner

    options = tuner.options
    say(f"legjax.tune: the cascade's inner loop first: smc alone, tuning {', '.join(inner.space.labels)} on the same "
        f"{options.batch} training scenarios and loss")  # fmt: skip
    for note in inner.notes:
        say(f"legjax.tune: inner loop: {note}")
    with _phase("inner loop (smc) first"):
        state, opt_state = inner.initial(say)
        progress = _Progress(inner.options.steps, say.quiet)
        while not inner.done(state):
            state, opt_state, row = inner.step(state, opt_state)
            progress.update(row, {k: row[f"gain_{k}"] for k in inner.space.labels})
        progress.close()
    gains = inner.space.decode(jnp.asarray(state.best_phi), inner.params.gains)
    directory = out / INNER_DIR
    directory.mkdir(exist_ok=True)
    path = directory / "gains.json"
    write_csv(directory / "history.csv", state.history)
    write_json(path, {"scheme": "smc", "gains": gains_to_dict(gains), "structure": {"force_law": inner.config.force_law},
                      "loss": state.best_loss, "steps_run": state.step, "options": _options_to_json(inner.options),
                      "note": f"the inner loop of the {options.scheme} run in {out}, tuned first (--inner-first)"})  # fmt: skip
    say(f"legjax.tune: inner loop tuned in {state.step} steps (loss {state.best_loss:.4g}): "
        + " ".join(f"{k}={v:.4g}" for k, v in inner.space.describe(state.best_phi).items()) + f"; {path}")
    path = str(path.resolve())  # a resumed run or a replay of its record may start elsewhere
    cascade = Tuner(dataclasses.replace(options, start=path, baseline_smc=options.baseline_smc or path))
    for note in cascade.notes[len(tuner.notes):]:  # what the cascade decided on top (its start)
        say(f"legjax.tune: {note}")
    return cascade


def _scenario_evaluation(tuner, tuned, out: Path, say) -> dict:
    """Held-out scenarios and corners for the tuned gains and the ablations, then the adversary;
    printed, and written to heldout_scenarios.csv (one row per controller and set)."""
    from legjax.io import write_csv
    from legjax.tuning.evaluation import evaluate, flat_rows, format_rows

    options = tuner.options
    with _phase("scenario evaluation (held-out, corners, ablations)"):
        evaluation = evaluate(tuner, tuned, say)
    print(format_rows(evaluation["rows"]))
    write_csv(out / "heldout_scenarios.csv", flat_rows(evaluation["rows"]))
    raw = evaluation["raw"]["held-out"]
    scores = np.where(raw["diverged"], np.inf, raw["ise_theta1_settled"])
    evaluation["random_worst"] = {"metric": "ise_theta1_settled", "value": float(np.max(scores)), "index": int(np.argmax(scores))}
    evaluation["adversary"] = None
    if options.adversary:
        from legjax.studies.adversary import worst_case

        say("legjax.tune: searching the worst scenario by gradient ascent on the plant, delay, bias and load knobs")
        heldout = evaluation["heldout"]
        params = tuner.params._replace(gains=tuned)
        with _phase("adversary"):
            worst = worst_case(tuner.config, params, options.family, heldout.keys, heldout.knobs, scores, progress=say)
        evaluation["adversary"] = worst
        state = "diverges" if worst["diverged"] else f"{worst['metric']} {worst['value']:.4g}"
        print(f"worst case found by gradient (from held-out scenario {worst['start_index']}): {state}; "
              f"worst random draw {evaluation['random_worst']['value']:.4g}; knobs {json.dumps(worst['knobs'])}")
    return evaluation


def _plot_scenario(tuner, tuned, evaluation, path: Path, limit) -> None:
    """Table 2 in a fair setting (the paper's structure under ideal force sensing) and the tuned
    gains, over the first held-out scenario, its knobs in the title."""
    import jax

    from legjax.rollout import rollout
    from legjax.scenarios import apply
    from legjax.tuning.evaluation import variants
    from legjax.tuning.report import plot_before_after

    heldout = evaluation["heldout"]
    knobs = jax.tree_util.tree_map(lambda v: v[0], heldout.knobs)
    key = heldout.keys[0]
    found = variants(tuner, tuned)
    base_config, base_params = found["Table 2, ideal force sensing"] if "Table 2, ideal force sensing" in found else found["tuned"]
    base = rollout(base_config, apply(base_params, knobs), key)
    tuned_traj = rollout(tuner.config, apply(tuner.params._replace(gains=tuned), knobs), key)
    k = {n: np.asarray(v) for n, v in knobs._asdict().items()}
    title = (f"held-out scenario 0: θ1(0)={float(k['theta1_0']):.2f}, a={float(k['ref_amplitude']):.2f}, ω={float(k['ref_omega']):.2f}, "
             f"A={float(k['disturbance_amplitude']):.1f} N·m, load={np.round(k['load'], 1).tolist()} @ {float(k['load_time']):.1f} s,\n"
             f"bias={float(k['encoder_bias']):+.3f} rad, p×{np.round(k['plant_factors'], 2).tolist()}, D={float(k['delay_factor']) * tuner.options.nominal_delay:.2f} s; "
             f"Table 2 with ideal force sensing (dashed) vs tuned ({tuner.config.force_sensor})")  # fmt: skip
    plot_before_after(path, base, tuned_traj, limit, title, "Table 2 (ideal f)", zoom_force=True)


def _finish(tuner, state, out: Path, elapsed: float, say: _Say) -> int:
    import dataclasses

    import jax
    import jax.numpy as jnp

    from legjax.config import PAPER_NAMES, default_params, gains_to_dict
    from legjax.io import git_commit, json_safe, write_csv, write_json
    from legjax.rollout import rollout
    from legjax.tuning.report import (
        MISMATCH_DRAWS,
        format_conditions,
        format_table,
        held_out,
        held_out_conditions,
        plot_before_after,
        plot_history,
        table_rows,
    )

    options = tuner.options
    tuned = tuner.space.decode(jnp.asarray(state.best_phi), tuner.params.gains)
    baseline = "hand-set" if options.scheme == "rhmpc" else "Table 2"  # rhmpc is not in the paper
    what = f"{options.scenario} scenarios" if options.scenario_varies else "seeds"
    say(f"legjax.tune: evaluating {baseline} and tuned gains on {options.test} held-out {what}")
    with _phase("held-out (start and tuned)"):
        results = held_out(tuner, tuned)
    rows = table_rows(results)
    print(format_table(rows, options.test, "scenarios" if options.scenario_varies else "seeds"))
    write_csv(out / "heldout.csv", rows)
    condition_rows = None
    evaluation = None
    if options.scenario_varies:  # MODEL.md §9's protocol: held-out scenarios, corners, ablations, the worst case
        evaluation = _scenario_evaluation(tuner, tuned, out, say)
    elif options.conditions:
        say(f"legjax.tune: evaluating both under the held-out conditions (mismatch: {MISMATCH_DRAWS} plants)")
        with _phase("held-out conditions"):
            condition_rows = held_out_conditions(tuner, tuned)
        print(format_conditions(condition_rows, baseline))
        write_csv(out / "heldout_conditions.csv", condition_rows)
    limit = float(tuner.params.torque_limit) if tuner.config.saturation else None
    with _phase("figures"):
        if evaluation is not None:
            _plot_scenario(tuner, tuned, evaluation, out / "before_after.png", limit)
        else:
            key = jax.random.PRNGKey(options.test_seeds[0])
            # "Before" is the paper's Table 2 in the paper's structure (its LESO order, k_pv = 0), under
            # the run's conditions: what the tuning improves on, even where the search started elsewhere.
            paper_config, paper_params = dataclasses.replace(options, order=None, delay_mismatch=0.0).setup(options.T)
            base_traj = rollout(paper_config, paper_params._replace(gains=default_params(paper_config).gains), key)
            tuned_traj = rollout(tuner.config, tuner.params._replace(gains=tuned), key)
            title = f"{PAPER_NAMES[options.scheme]}: {baseline} vs tuned, held-out seed {options.test_seeds[0]}, {tuner.config.force_sensor} force sensing"
            plot_before_after(out / "before_after.png", base_traj, tuned_traj, limit, title, baseline)
        plot_history(out / "loss.png", state.history, f"{options.scheme}: training loss", baseline)
    # gains.json comes last: its presence means the run finished, so an interrupted one resumes.
    run_info = json.loads((out / "run.json").read_text())
    losses = {r["metric"]: r for r in rows}["loss"]
    write_json(out / "gains.json", json_safe({
        "scheme": options.scheme,
        "gains": gains_to_dict(tuned),
        # What the gains mean: `simulate --gains` and `mc --gains` replay the loop with this structure.
        "structure": {"order": tuner.config.order, "z0_mode": tuner.config.z0_mode, "force_law": tuner.config.force_law,
                      "smith_filter": tuner.config.smith_filter},
        "baseline_gains": gains_to_dict(tuner.params.gains),
        "tuned": tuner.space.labels,
        "loss": {
            "train_best": state.best_loss, "train_best_step": state.best_step,
            "train_baseline": tuner.baseline_loss(),
            "heldout_baseline": losses["baseline"], "heldout_tuned": losses["tuned"], "heldout_ratio": losses["ratio"],
        },
        "heldout_diverged": {"baseline": int(np.sum(results["baseline"]["diverged"])), "tuned": int(np.sum(results["tuned"]["diverged"]))},
        "heldout_conditions": condition_rows,
        "scenario_evaluation": None if evaluation is None else {k: evaluation[k] for k in ("rows", "adversary", "random_worst")},
        "population": state.population,
        "notes": tuner.notes,
        "train_seeds": options.train_seeds, "test_seeds": options.test_seeds,
        "steps_run": state.step, "stopped_early": state.stopped_early,
        "command": run_info["command"], "options": run_info["options"],
        "versions": _versions(), "git_commit": git_commit(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "elapsed_s": elapsed,
    }))  # fmt: skip
    written = ["gains.json", "history.csv", "heldout.csv"]
    written += ["heldout_scenarios.csv"] if evaluation is not None else ["heldout_conditions.csv"] if options.conditions else []
    written += [f"{INNER_DIR}/gains.json"] if (out / INNER_DIR / "gains.json").is_file() else []
    say(f"legjax.tune: wrote {out}/{', '.join(written)}, before_after.png, loss.png")
    say(f"legjax.tune: replay with: python -m legjax.simulate --scheme {options.scheme} --gains {out}/gains.json --plot tuned.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
