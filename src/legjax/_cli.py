"""Shared command-line plumbing: float64 on, one-line errors, exit status 2 for bad input."""

import argparse
import sys


class UsageError(Exception):
    """Bad command-line input; reported as one line with exit status 2."""


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):  # argparse would print the usage block too
        raise UsageError(message)


def enable_float64() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    print("legjax: float64 enabled (jax_enable_x64)", file=sys.stderr)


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
