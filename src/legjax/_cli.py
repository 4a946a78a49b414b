"""Shared command-line plumbing: XLA settings and float64 before JAX starts, one-line errors, exit
status 2 for bad input.

Bad input gives one line on stderr and nothing else: a command checks all of its input first, and
only then says that it runs in float64 (`announce_float64`), as the first line about the work."""

import argparse
import os
import sys
from typing import Literal

from legjax.checks import InputError


class UsageError(Exception):
    """Bad command-line input; reported as one line with exit status 2."""


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):  # argparse would print the usage block too
        raise UsageError(message)


def start_jax(host_devices: int | None = None, cache: bool = True) -> None:
    """legjax's XLA settings (legjax.backend) and float64, before anything touches JAX's backend;
    and the persistent compilation cache (`legjax.backend.cache_directory`), or, with `cache` False,
    no persistent cache at all: every program compiled afresh.

    host_devices: split the CPU into that many XLA devices (sharded batches), unless XLA_FLAGS
    already chooses. A `main` called from a program whose JAX backend is already running keeps
    that backend's settings. Says nothing: `announce_float64` tells the user once every input
    check has passed.
    """
    from legjax.backend import configure_xla, disable_compilation_cache, enable_compilation_cache

    configure_xla(host_devices=host_devices, late="keep")
    import jax

    jax.config.update("jax_enable_x64", True)
    if cache:
        enable_compilation_cache()  # off where $LEGJAX_NO_CACHE or $LEGJAX_CACHE_DIR=off say so
    else:
        disable_compilation_cache()


def add_cache_argument(parser) -> None:
    parser.add_argument("--no-cache", action="store_true",
                        help="compile every program afresh instead of loading it from legjax's compilation cache "
                             "(default location ~/.cache/legjax/xla-jax<version>; $LEGJAX_CACHE_DIR moves it)")  # fmt: skip


FLOAT64_NOTICE = "legjax: float64 enabled (jax_enable_x64)"


def announce_float64() -> None:
    """Say, on stderr, that the command computes in float64. Call it once, after the last check of
    the input (so that bad input stays one error line) and before the work it describes."""
    print(FLOAT64_NOTICE, file=sys.stderr, flush=True)


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def fail(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}".replace("\n", " "), file=sys.stderr)
    return 2


def parse_saturation(text: str) -> float | Literal[False] | None:
    """--saturation as `legjax.configure` takes it: a torque limit in N·m (a float, checked by
    configure), False for 'none' (no saturation), None for 'default' (the scheme's default)."""
    if text.lower() == "none":
        return False
    if text.lower() == "default":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number, 'none' or 'default'") from None


def add_saturation_argument(parser) -> None:
    """--saturation, shared by simulate, mc and tune: args.saturation is parse_saturation's value."""
    parser.add_argument("--saturation", type=parse_saturation, default=None, metavar="LIMIT|none",
                        help="torque limit in N·m, or 'none' (default: 200 for ladrc4/sp/rhmpc, none otherwise)")  # fmt: skip


def check_out_dir(directory, force: bool) -> None:
    """Refuse an --out directory that would be overwritten (unless force) or cannot be made."""
    from pathlib import Path

    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise InputError(f"--out {str(directory)!r} exists and is not a directory")
    if directory.is_dir() and any(directory.iterdir()) and not force:
        raise InputError(f"--out {str(directory)!r} is not empty; pass --force to write into it or choose another --out")
    if not directory.parent.is_dir():
        raise InputError(f"--out {str(directory)!r}: directory {str(directory.parent)!r} does not exist")


def add_force_sensor_arguments(parser, default: str | None = "ideal", default_text: str = "ideal") -> None:
    """--force-sensor and --force-bandwidth, shared by simulate, mc and tune."""
    from legjax.config import FORCE_SENSORS

    parser.add_argument("--force-sensor", default=default, choices=FORCE_SENSORS,
                        help="contact-force measurement: ideal (the paper's, same instant), delay (one step late) or lowpass "
                             f"(first order, --force-bandwidth, one step late); default {default_text}")  # fmt: skip
    parser.add_argument("--force-bandwidth", type=float, default=None, help="bandwidth ω_f of the lowpass force sensor in rad/s (default 200)")


def apply_recorded_run_options(args) -> None:
    """Fill the predictor (sp), force sensor and force bandwidth that `args` leaves unset (None)
    from the run a `--gains` file records (`legjax.io.recorded_run_options`); the predictor is
    then 'oracle' where neither says. Explicit options win, and a --scenario or a force_sensor
    knob chooses the force sensing instead of the file."""
    from legjax.io import recorded_run_options

    recorded = recorded_run_options(args.gains) if isinstance(args.gains, str) else {}
    if getattr(args, "predictor", "") is None:
        args.predictor = (recorded.get("predictor") if args.scheme == "sp" else None) or "oracle"
    # The family's force sensing (--scenario, or a force_sensor knob) wins over the file's.
    chosen_by_scenario = getattr(args, "scenario", None) is not None or any(
        str(k).startswith("force_sensor=") for k in (getattr(args, "knob", None) or []))  # fmt: skip
    if getattr(args, "force_sensor", "") is None and "force_sensor" in recorded and not chosen_by_scenario:
        args.force_sensor = recorded["force_sensor"]
    if getattr(args, "force_bandwidth", "") is None and getattr(args, "force_sensor", None) == "lowpass":
        args.force_bandwidth = recorded.get("force_bandwidth")  # the run's bandwidth (recorded only for its lowpass sensor)


# (argparse dest, Config field) of the rhmpc options
_RHMPC_OPTIONS = (("horizon", "mpc_horizon"), ("moves", "mpc_moves"), ("interval", "mpc_interval"), ("qp_iterations", "qp_iterations"),
                  ("offset_free", "mpc_offset_free"))  # fmt: skip


def add_rhmpc_arguments(parser) -> None:
    """--horizon, --moves, --interval, --qp-iterations and --offset-free of the receding-horizon MPC (rhmpc)."""
    parser.add_argument("--horizon", type=int, default=None, help="rhmpc: prediction intervals H (default 10)")
    parser.add_argument("--moves", type=int, default=None, help="rhmpc: free moves N_u ≤ H (default 3)")
    parser.add_argument("--interval", type=float, default=None, help="rhmpc: control interval Δt_c in s, a multiple of --dt (default 0.01)")
    parser.add_argument("--qp-iterations", type=int, default=None, help="rhmpc: ADMM iterations per QP (default 25)")
    parser.add_argument("--offset-free", action="store_true", default=None,
                        help="rhmpc: a joint-torque disturbance estimate in the prediction model, corrected every interval "
                             "from the measured velocity with the gain k_d (constant loads leave no steady θ1 error)")  # fmt: skip


def rhmpc_options(args) -> dict:
    """The Config fields of the rhmpc options given on the command line."""
    return {field: getattr(args, name) for name, field in _RHMPC_OPTIONS if getattr(args, name, None) is not None}


def add_scenario_arguments(parser, defaults: str = "") -> None:
    """--scenario, --knob, --outer-feedback, --z0-mode, --force-law, --force-reference and --force-samples (MODEL.md §9), shared by
    simulate, mc and tune; `scenario_options(args)` turns them into a Family and Config fields.
    defaults: a note on the command's own defaults, appended to --scenario's help."""
    from legjax.config import FORCE_LAWS, OUTER_FEEDBACK, Z0_MODES
    from legjax.scenarios import FAMILIES

    parser.add_argument("--scenario", default=None, choices=tuple(FAMILIES),
                        help="scenario family (MODEL.md §9): paper (the default: the paper's one scenario) or realistic; "
                             "each rollout draws its knobs from its key" + (f"; {defaults}" if defaults else ""))  # fmt: skip
    parser.add_argument("--knob", action="append", default=[], metavar="NAME=LO:HI|NAME=VALUE",
                        help="override a knob of the scenario family: a range, a fixed value, noise=on|off or "
                             "force_sensor=KIND (repeatable)")  # fmt: skip
    parser.add_argument("--outer-feedback", default=None, choices=OUTER_FEEDBACK,
                        help="sp: 'cut' feeds the LESO the predictor's output alone (default on)")
    parser.add_argument("--z0-mode", default=None, choices=Z0_MODES,
                        help="LADRC schemes: the LESO's initial state, absolute ẑ(0) = z0 (the default), relative to its first "
                             "measurement, or bumpless (relative, and the first θ1d* handed to the SMC is that measurement)")  # fmt: skip
    parser.add_argument("--smith-filter", default=None, choices=("on", "off"),
                        help="sp: the filtered Smith predictor, its time constant the gain Tf (default off)")
    parser.add_argument("--force-law", default=None, choices=FORCE_LAWS,
                        help="SMC force law: proportional (Eq. 19, the default) or integral (adds K_i of the gains)")
    add_force_reference_argument(parser, "the gains file's, else direct")
    add_force_samples_argument(parser, "the gains file's, else all")
    add_command_scaling_argument(parser, "the gains file's, else off")
    add_force_decoupling_argument(parser, "the gains file's, else off")


def add_force_decoupling_argument(parser, default_text: str) -> None:
    parser.add_argument("--force-decoupling", default=None, choices=("on", "off"),
                        help="SMC: take out of the force command the force that its motion terms (K_p L r1) cause in the "
                             f"controller's model, as hybrid force/position control decouples them (docs/model.md); default {default_text}")  # fmt: skip


def add_command_scaling_argument(parser, default_text: str) -> None:
    parser.add_argument("--command-scaling", default=None, choices=("on", "off"),
                        help="under a sampled force sensor and the torque limit: scale the joint-torque command to the limit, keeping its "
                             f"direction, instead of leaving each joint to the motors' clip (docs/model.md); default {default_text}")  # fmt: skip


def add_force_samples_argument(parser, default_text: str) -> None:
    from legjax.config import FORCE_SAMPLES

    parser.add_argument("--force-samples", default=None, choices=FORCE_SAMPLES,
                        help="integral force law under a sampled force sensor: feed back all of its samples, or regular (replace "
                             f"those taken near the singularity, sin θ1 ≈ 0, by the reference through the sensor's model); default {default_text}")  # fmt: skip


def add_force_reference_argument(parser, default_text: str) -> None:
    from legjax.config import FORCE_REFERENCES

    parser.add_argument("--force-reference", default=None, choices=FORCE_REFERENCES,
                        help="what the SMC's force feedback compares the sampled force with: direct (f_d, the paper's) or matched "
                             f"(f_d through the force sensor's model, which removes the sensor's lag from the tracking); default {default_text}")  # fmt: skip


def scenario_options(args):
    """(Family or None, Config fields) from the arguments of `add_scenario_arguments` (and
    --force-sensor, where the command has it: an explicit --force-sensor wins over the family's).

    The Family is None when neither --scenario nor --knob was given: the paper's scenario on the
    command's own path, as before scenarios existed. ValueError names a bad knob."""
    import dataclasses

    from legjax.scenarios import family, parse_knob

    knobs = dict(parse_knob(text) for text in args.knob)
    fam = None
    if args.scenario is not None or knobs:
        fam = family(args.scenario or "paper", **knobs)  # Family checks every knob and its force sensor
        if getattr(args, "force_sensor", None) is not None:
            fam = dataclasses.replace(fam, force_sensor=args.force_sensor)
    fields = {name: getattr(args, name) for name in ("outer_feedback", "z0_mode", "force_law", "force_reference", "force_samples")
              if getattr(args, name, None) is not None}
    if args.smith_filter is not None:
        fields["smith_filter"] = args.smith_filter == "on"
    if getattr(args, "command_scaling", None) is not None:
        fields["command_scaling"] = args.command_scaling == "on"
    if getattr(args, "force_decoupling", None) is not None:
        fields["force_decoupling"] = args.force_decoupling == "on"
    return fam, fields
