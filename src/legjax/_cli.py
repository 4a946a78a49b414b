"""Shared command-line plumbing: XLA settings and float64 before JAX starts, one-line errors, exit
status 2 for bad input."""

import argparse
import os
import sys


class UsageError(Exception):
    """Bad command-line input; reported as one line with exit status 2."""


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):  # argparse would print the usage block too
        raise UsageError(message)


def start_jax(host_devices: int | None = None) -> None:
    """legjax's XLA settings (legjax.backend) and float64, before anything touches JAX's backend.

    host_devices: split the CPU into that many XLA devices (sharded batches), unless XLA_FLAGS
    already chooses. A `main` called from a program whose JAX backend is already running keeps
    that backend's settings. Says nothing: `announce_float64` tells the user once the input is
    known good.
    """
    from legjax.backend import configure_xla

    configure_xla(host_devices=host_devices, late="keep")
    import jax

    jax.config.update("jax_enable_x64", True)


def announce_float64() -> None:
    print("legjax: float64 enabled (jax_enable_x64)", file=sys.stderr)


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def fail(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}".replace("\n", " "), file=sys.stderr)
    return 2


def parse_float_or_none(text: str) -> float | None:
    if text.lower() == "none":
        return None
    if text == "default":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or 'none'") from None


def check_out_dir(directory, force: bool) -> None:
    """Refuse an --out directory that would be overwritten (unless force) or cannot be made."""
    from pathlib import Path

    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"--out {str(directory)!r} exists and is not a directory")
    if directory.is_dir() and any(directory.iterdir()) and not force:
        raise ValueError(f"--out {str(directory)!r} is not empty; pass --force to write into it or choose another --out")
    if not directory.parent.is_dir():
        raise ValueError(f"--out {str(directory)!r}: directory {str(directory.parent)!r} does not exist")


def add_force_sensor_arguments(parser, default: str | None = "ideal", default_text: str = "ideal") -> None:
    """--force-sensor and --force-bandwidth, shared by simulate, mc and tune."""
    from legjax.config import FORCE_SENSORS

    parser.add_argument("--force-sensor", default=default, choices=FORCE_SENSORS,
                        help="contact-force measurement: ideal (the paper's, same instant), delay (one step late) or lowpass "
                             f"(first order, --force-bandwidth, one step late); default {default_text}")  # fmt: skip
    parser.add_argument("--force-bandwidth", type=float, default=None, help="bandwidth ω_f of the lowpass force sensor in rad/s (default 200)")


# (argparse dest, Config field) of the rhmpc options
_RHMPC_OPTIONS = (("horizon", "mpc_horizon"), ("moves", "mpc_moves"), ("interval", "mpc_interval"), ("qp_iterations", "qp_iterations"))


def add_rhmpc_arguments(parser) -> None:
    """--horizon, --moves, --interval and --qp-iterations of the receding-horizon MPC (rhmpc)."""
    parser.add_argument("--horizon", type=int, default=None, help="rhmpc: prediction intervals H (default 10)")
    parser.add_argument("--moves", type=int, default=None, help="rhmpc: free moves N_u ≤ H (default 3)")
    parser.add_argument("--interval", type=float, default=None, help="rhmpc: control interval Δt_c in s, a multiple of --dt (default 0.01)")
    parser.add_argument("--qp-iterations", type=int, default=None, help="rhmpc: ADMM iterations per QP (default 25)")


def rhmpc_options(args) -> dict:
    """The Config fields of the rhmpc options given on the command line."""
    return {field: getattr(args, name) for name, field in _RHMPC_OPTIONS if getattr(args, name, None) is not None}
