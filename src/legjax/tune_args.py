"""`python -m legjax.tune`'s command line: its parser, the options it builds (checked before anything
compiles), and a run's run.json (the options as JSON, the format, the versions that wrote it).
"""

import json
import platform
from pathlib import Path

from legjax._cli import (
    ArgumentParser,
    add_cache_argument,
    add_force_sensor_arguments,
    add_saturation_argument,
    add_scenario_arguments,
)
from legjax.checks import InputError

PROG = "python -m legjax.tune"
INNER_DIR = "smc"  # --inner-first: the cascade's inner loop, tuned first (its gains.json and history.csv)


RUN_FORMAT = "legjax-tune-run/1"


def parser() -> ArgumentParser:
    from legjax.controllers.smith_predictor import PREDICTORS
    from legjax.disturbance import DISTURBANCES
    from legjax.gains import SCHEMES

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
                   help="gradient mode (default reverse for sp, with the delay lines' history adjoint, and for rhmpc; "
                        "forward otherwise, its memory independent of T)")
    p.add_argument("--weights", default=None, help="weights of ISE_θ1, ISE_f, the torque penalty, (optional 4th) the settled ISE_θ1 "
                   "and (optional 5th) the commanded torque's peak beyond the limit (default 0.25,1,1,1,30 for sp, else 1,1,1)")
    add_scenario_arguments(p, defaults="tune's sp defaults: --scenario realistic --z0-mode bumpless --force-law integral --force-reference matched --force-samples regular --command-scaling on --force-decoupling on; "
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
    p.add_argument("--max-ms", type=float, default=None,
                   help="a robustness term in the loss: the nominal loop's peak sensitivity M_s (broken at the outer measurement) "
                        "at most this (ladrc, ladrc4, sp; docs/tuning.md)")
    p.add_argument("--delay-interval", default=None, metavar="LO:HI",
                   help="a robustness term in the loss: M_s at most --max-ms (default 2) for every true sensor delay in LO..HI s, "
                        "the predictor keeping its own")
    p.add_argument("--robust-weight", type=float, default=10.0, help="weight of the robustness term (default 10)")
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


def options_from_args(args):
    from legjax.tuning import TuneOptions

    weights = None
    if args.weights is not None:
        try:
            weights = tuple(float(w) for w in args.weights.split(","))
        except ValueError:
            raise InputError(f"--weights {args.weights!r} must be three to five comma-separated numbers") from None
        if len(weights) not in (3, 4, 5):
            raise InputError(f"--weights {args.weights!r} must be three to five comma-separated numbers")
    from legjax.scenarios import parse_knob

    if args.outer_feedback is not None:
        raise InputError("--outer-feedback is not tuned: the run evaluates the cut beside the result (the ablation); "
                         "use it with simulate or mc")  # fmt: skip
    knobs = tuple(parse_knob(item) for item in args.knob)
    # The tuner's force sensing is --force-sensor's (one option for training and evaluation); a
    # force_sensor knob says the same thing.
    sensor_knobs = [value for name, value in knobs if name == "force_sensor"]
    if sensor_knobs:
        from legjax.config import FORCE_SENSORS

        if sensor_knobs[-1] not in FORCE_SENSORS or (args.force_sensor is not None and args.force_sensor != sensor_knobs[-1]):
            raise InputError(f"--knob force_sensor={sensor_knobs[-1]!r} must be one of {list(FORCE_SENSORS)} and agree with --force-sensor")
        args.force_sensor = sensor_knobs[-1]
        knobs = tuple(k for k in knobs if k[0] != "force_sensor")
    bounds = []
    for item in args.bound:
        try:
            name, rng = item.split("=")
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise InputError(f"--bound {item!r} must read NAME=LO:HI") from None
        bounds.append((name, lo, hi))
    interval = None
    if args.delay_interval is not None:
        try:
            interval = tuple(float(v) for v in args.delay_interval.split(":"))
        except ValueError:
            interval = ()
        if len(interval) != 2:
            raise InputError(f"--delay-interval {args.delay_interval!r} must read LO:HI (true delays in s)")
    population = {"--keep": args.keep, "--spread": args.spread, "--population-steps": args.population_steps}
    if args.starts == 1 and any(v is not None for v in population.values()):
        given = [k for k, v in population.items() if v is not None]
        raise InputError(f"{', '.join(given)} shape the population search, which --starts 1 turns off")
    options = TuneOptions.recommended(
        args.scheme, tune=tuple(n for n in args.tune.split(",") if n) if args.tune is not None else None,
        bounds=tuple(bounds), disturbance=args.disturbance, delay=args.delay, saturation=args.saturation,
        predictor=args.predictor, T=args.T, dt=args.dt, seed=args.seed, batch=args.batch, test=args.test,
        steps=args.steps, short_T=args.short_T, short_steps=args.short_steps, lr=args.lr, clip=args.clip,
        patience=args.patience, mode=args.mode, weights=weights, checkpoint_every=args.checkpoint_every,
        mismatch=args.mismatch, delay_mismatch=args.delay_mismatch, order=args.order, aggregate=args.aggregate, starts=args.starts, keep=args.keep,
        spread=args.spread, population_steps=args.population_steps, force_sensor=args.force_sensor,
        force_bandwidth=args.force_bandwidth, conditions=not args.no_conditions, scenario=args.scenario,
        knobs=knobs or None, z0_mode=args.z0_mode, force_law=args.force_law,
        force_reference=args.force_reference, force_samples=args.force_samples, baseline_smc=args.baseline_smc,
        command_scaling=None if args.command_scaling is None else args.command_scaling == "on",
        force_decoupling=None if args.force_decoupling is None else args.force_decoupling == "on",
        smith_filter=None if args.smith_filter is None else args.smith_filter == "on", start=args.start,
        reference_feedforward=None if args.reference_feedforward is None else args.reference_feedforward == "on",
        inner_first=inner_first(args),
        adversary=False if args.no_adversary else None, max_ms=args.max_ms, delay_interval=interval,
        robust_weight=args.robust_weight,
    )  # fmt: skip
    return options


def inner_first(args) -> bool | None:
    """--inner-first (None: the scheme's default); --start is a start of the user's own, which the
    inner loop tuned first would replace."""
    if args.start is not None:
        if args.inner_first == "on":
            raise InputError("--inner-first on tunes the start itself; give it or --start, not both")
        return False
    return None if args.inner_first is None else args.inner_first == "on"


def options_to_json(options) -> dict:
    import dataclasses

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(options).items()}


def options_from_json(data: dict):
    from legjax.tuning import TuneOptions

    return TuneOptions.from_json(data)


def read_run(directory: Path) -> dict:
    path = directory / "run.json"
    if not directory.is_dir():
        raise InputError(f"--resume {str(directory)!r} is not a directory")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"--resume {str(directory)!r} holds no readable run.json: {err}") from None
    if not isinstance(data, dict) or data.get("format") != RUN_FORMAT or "options" not in data or "run_id" not in data:
        raise InputError(f"--resume {str(directory)!r} is not a legjax tuning run (run.json has another format)")
    return data


def versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("legjax", "jax", "jaxlib", "optax", "numpy", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out
