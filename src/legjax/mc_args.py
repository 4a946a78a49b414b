"""`python -m legjax.mc`'s command line: its parser, the `Study` its options describe (checked before
anything compiles), the scenario or corner set they choose, and a study's study.json.
"""

import json
from pathlib import Path

from legjax._cli import (
    ArgumentParser,
    add_cache_argument,
    add_force_sensor_arguments,
    add_rhmpc_arguments,
    add_saturation_argument,
    add_scenario_arguments,
    apply_recorded_run_options,
    rhmpc_options,
    scenario_options,
)
from legjax.checks import InputError
from legjax.cluster import add_cluster_arguments

PROG = "python -m legjax.mc"


OUTPUTS = ("summary.json", "summary.csv", "samples.npz", "bands.png", "histograms.png", "delay_margin.png")


STUDY_FILE = "study.json"


STUDY_FORMAT = "legjax-mc-study/1"
CPU_CHUNK, ACCELERATOR_CHUNK = 128, 4096  # default rollouts per device per call (docs/scaling.md)


def parser() -> ArgumentParser:
    from legjax.controllers.smith_predictor import PREDICTORS
    from legjax.disturbance import DISTURBANCES
    from legjax.gains import SCHEMES

    p = ArgumentParser(prog=PROG, description="Monte Carlo study of one control scheme over disturbances, plant mismatch and delays.")
    p.add_argument("--scheme", default=None, choices=SCHEMES, help="control scheme (required unless --resume)")
    p.add_argument("--n", type=int, default=None, help="rollouts per delay (default 256; the corner set has 64)")
    p.add_argument("--seed", type=int, default=0, help="study seed; sample i uses fold_in(PRNGKey(seed), i)")
    p.add_argument("--disturbance", default="uniform", choices=DISTURBANCES)
    p.add_argument("--mismatch", type=float, default=None,
                   help="scale each true p_i by U(1−m, 1+m) (default 0); with --corners, the corner plants' 1 ± m (default 0.2)")
    p.add_argument("--corners", action="store_true",
                   help="the corner set of MODEL.md §9: 2^5 plants at 1 ± --mismatch times the true delay at D'·(1 ± --delay-mismatch)")
    p.add_argument("--delay-mismatch", type=float, default=None, help="with --corners: the true delays D'·(1 ± r) (default 0.2)")
    p.add_argument("--delay", default=None, help="sensor delay (s) or grid START:STOP:STEP or a,b,c")
    p.add_argument("--predictor-delay", type=float, default=None,
                   help="sp: hold the Smith predictor's D' (s) while --delay sets or sweeps the true delay (default: D' = D)")
    p.add_argument("--predictor", default=None, choices=PREDICTORS, help="Smith predictor for sp (default the --gains file's run's, else oracle)")
    add_saturation_argument(p)
    p.add_argument("--gains", default=None, help="JSON gains file (e.g. a tuning run's gains.json)")
    add_force_sensor_arguments(p, default=None, default_text="the scenario's, else ideal")
    add_scenario_arguments(p)
    add_rhmpc_arguments(p)
    p.add_argument("--T", type=float, default=30.0)
    p.add_argument("--dt", type=float, default=0.001)
    p.add_argument("--chunk", type=int, default=None,
                   help=f"rollouts per device per call, the unit of the chunk files (default {CPU_CHUNK} on a CPU, {ACCELERATOR_CHUNK} on a GPU)")
    p.add_argument("--out", default=None, help="output directory (default mc-<scheme>)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out directory")
    p.add_argument("--resume", default=None, metavar="DIR", help="finish the study in DIR from its chunk files (options from its study.json)")
    p.add_argument("--quiet", action="store_true")
    add_cache_argument(p)
    add_cluster_arguments(p)
    return p


# Options that define the study (recorded in study.json, and taken from it by --resume).
STUDY_OPTIONS = ("scheme", "n", "seed", "disturbance", "mismatch", "delay", "predictor", "saturation", "gains", "force_sensor",
                  "force_bandwidth", "horizon", "moves", "interval", "qp_iterations", "T", "dt", "chunk")  # fmt: skip


# Options recorded in study.json since a later change, each with the value a study.json without it stands for: the
# scenario options (none: a study without a scenario), --predictor-delay since the margins (none: D' = D),
# --force-reference and rhmpc's --offset-free since theirs (none: direct, not offset-free), --force-samples
# and --command-scaling since theirs (none: all, off), --force-decoupling since its (none: off).
SCENARIO_OPTIONS = {"scenario": None, "knob": [], "outer_feedback": None, "z0_mode": None, "force_law": None, "force_reference": None, "force_samples": None, "command_scaling": None, "force_decoupling": None, "offset_free": None, "corners": False,
                     "delay_mismatch": None, "predictor_delay": None}  # fmt: skip


def study_of(args):
    """The Study the (checked) options describe; ValueError names a bad one."""
    import jax

    from legjax.run import configure
    from legjax.studies.montecarlo import Study, parse_grid
    from legjax.validation import validate

    apply_recorded_run_options(args)  # the predictor and force sensor a gains file's run used, unless given
    if isinstance(args.gains, str):
        from legjax.io import load_gains_file, load_gains_structure

        path = args.gains
        args.gains = load_gains_file(path, args.scheme)  # the values (checked), so that study.json holds them
        # What the gains were tuned with (ẑ(0)'s mode, the force law, the filter), unless told
        # otherwise, as `configure` does for a path: study.json then records it beside the values.
        for name, value in load_gains_structure(path).items():
            if getattr(args, name) is None:
                setattr(args, name, ("on" if value else "off") if name in ("smith_filter", "command_scaling", "force_decoupling") else value)
    fam, fields = scenario_of(args)
    if args.force_sensor is not None:
        fields["force_sensor"] = args.force_sensor
    grid = parse_grid(args.delay) if args.delay is not None else None
    if args.chunk is None:
        args.chunk = CPU_CHUNK if jax.default_backend() == "cpu" else ACCELERATOR_CHUNK
    config, params = configure(
        args.scheme, disturbance=args.disturbance, T=args.T, dt=args.dt, delay=max(grid) if grid else None,
        predictor_delay=args.predictor_delay, saturation=args.saturation, predictor=args.predictor, gains=args.gains, force_bandwidth=args.force_bandwidth,
        scenario=fam, **fields, **rhmpc_options(args),
    )  # fmt: skip
    validate(config, params)
    return Study(config, params, n=args.n, seed=args.seed, mismatch=0.0 if args.corners else args.mismatch, delays=grid,
                 chunk=args.chunk, scenario=fam, corners=args.corners, predictor_delay=args.predictor_delay)  # fmt: skip


def scenario_of(args):
    """The study's scenario Family (or None) and Config fields; resolves --n, --mismatch and
    --delay-mismatch in args (study.json records the values used). ValueError for a bad mix."""
    import dataclasses

    from legjax.plant import default_plant
    from legjax.scenarios import PAPER
    from legjax.studies.draws import check_mismatch
    from legjax.studies.montecarlo import N_CORNERS

    fam, fields = scenario_options(args)
    if not args.corners:
        if args.delay_mismatch is not None:
            raise InputError("--delay-mismatch sets the corner set's true delays (with --corners); a scenario varies the true delay "
                             "with --knob delay_factor=LO:HI")  # fmt: skip
        args.n = 256 if args.n is None else args.n
        args.mismatch = 0.0 if args.mismatch is None else args.mismatch
        if args.mismatch and fam is not None and (fam.name != "paper" or fam.plant_factors != (1.0, 1.0)):
            raise InputError(f"--mismatch applies to the paper scenario; the {fam.name!r} family draws the true plant itself "
                             "(set its range with --knob plant_factors=LO:HI)")  # fmt: skip
        return fam, fields
    if args.scenario not in (None, "paper") or args.knob:
        given = ([f"--scenario {args.scenario}"] if args.scenario not in (None, "paper") else []) + [f"--knob {k}" for k in args.knob]
        raise InputError(f"--corners keeps every knob but the plant and delay factors at the paper's values (MODEL.md §9); drop {given}")
    if args.n not in (None, N_CORNERS):
        raise InputError(f"--n {args.n}: the corner set is {N_CORNERS} rollouts (2^5 plants × 2 delays); drop --n")
    m = 0.2 if args.mismatch is None else args.mismatch
    r = 0.2 if args.delay_mismatch is None else args.delay_mismatch
    check_mismatch(m, default_plant().p)
    if not 0.0 <= r < 1.0:
        raise InputError(f"--delay-mismatch {r!r} must be in [0, 1): the corner delays are D'·(1 ± r)")
    args.n, args.mismatch, args.delay_mismatch = N_CORNERS, m, r
    fam = dataclasses.replace(PAPER, plant_factors=(1.0 - m, 1.0 + m), delay_factor=(1.0 - r, 1.0 + r), force_sensor=args.force_sensor)
    return fam, fields


def read_study(out: Path) -> dict:
    path = out / STUDY_FILE
    if not out.is_dir():
        raise InputError(f"--resume {str(out)!r} is not a directory")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"--resume {str(out)!r} holds no readable {STUDY_FILE}: {err}") from None
    if not isinstance(data, dict) or data.get("format") != STUDY_FORMAT or not isinstance(data.get("options"), dict):
        raise InputError(f"--resume {str(out)!r} is not a legjax.mc study ({STUDY_FILE} has another format)")
    if (out / "summary.json").is_file():
        raise InputError(f"--resume {str(out)!r}: the study there is finished (summary.json); nothing to resume")
    missing = [name for name in STUDY_OPTIONS if name not in data["options"]]
    if missing:
        raise InputError(f"--resume {str(out)!r}: {STUDY_FILE} lacks the options {missing}")
    return data
