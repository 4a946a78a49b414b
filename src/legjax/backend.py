"""XLA settings that legjax runs with, applied before JAX starts its backend.

XLA:CPU runs a `while` loop (a `lax.scan`) as one thunk per fused kernel unless its cost analysis
says the loop touches fewer bytes than `xla_cpu_small_while_loop_byte_threshold` (XLA's
SmallWhileLoopHoistingPass; default 1024 bytes). Then it compiles the whole loop into one
function, with no per-kernel dispatch. A rollout's loop carries delay lines and parameters and
never qualifies by default; with the threshold below, one 30 s rollout runs several times faster
(docs/performance.md, where the threshold was chosen by measurement).

XLA reads XLA_FLAGS once, when the backend starts, so `configure` must run before the first JAX
computation. The command-line tools and the test suite call it; a Python user calls
`legjax.configure_xla()` first thing. It appends to the user's XLA_FLAGS and never overrides a
setting the user made.
"""

import os

from legjax.checks import InputError

# Bytes a loop may touch (over all its iterations) and still be compiled as one function. Chosen
# by measurement (`python -m legjax.bench.threshold`, docs/performance.md): it admits a single
# rollout, a tuning batch and its gradient loops (10-30x faster than XLA's default); from 1e6 to
# 1e12 the figures differ by no more than the machine's noise in the latest sweep.
LOOP_THRESHOLD = 10**8
_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
_EXTRA = "--xla_backend_extra_options"
_HOST_DEVICES = "--xla_force_host_platform_device_count"


def parse_xla_flags(text: str) -> list[tuple[str, str | None]]:
    """XLA_FLAGS as XLA reads them (`ParseArgvFromString`, xla/parse_flags_from_env.cc): flags
    separated by whitespace, each `--name`, `--name=value` or `--name="value with spaces"` (or
    single quotes; a backslash escapes in double quotes), read until the first word that is not a
    flag. Returns (name, value) pairs, value None for a bare flag; a repeated flag appears each time.
    (A value of XLA_FLAGS that does not start with '-' names a file of flags: no pairs.)"""
    flags, i, n = [], 0, len(text)
    whitespace = " \t\n\r"  # XLA's kWS
    while i < n and text[i] in whitespace:
        i += 1
    while i < n and text[i] == "-":
        j = i
        while j < n and (text[j].isascii() and (text[j].isalnum() or text[j] in "-_")):
            j += 1
        name = text[i:j]
        if j + 1 < n and text[j] == "=" and text[j + 1] in "'\"":
            quote, j, value = text[j + 1], j + 2, []
            while j < n and text[j] != quote:
                if quote == '"' and text[j] == "\\" and j + 1 < n:
                    j += 1
                value.append(text[j])
                j += 1
            flags.append((name, "".join(value)))
            j += 1  # past the closing quote
        else:
            end = j
            while end < n and text[end] not in whitespace:
                end += 1
            flags.append((name, text[j + 1 : end] if j < end and text[j] == "=" else None))
            j = end
        i = j
        while i < n and text[i] in whitespace:
            i += 1
    return flags


def _extra_options(flags: list[tuple[str, str | None]]) -> dict[str, str]:
    """The --xla_backend_extra_options map: XLA merges every occurrence's key=value entries."""
    options = {}
    for name, value in flags:
        if name == _EXTRA and value:
            for item in value.split(","):
                if item:
                    key, _, entry = item.partition("=")
                    options[key] = entry
    return options


def xla_flags_text(value: str | None = None) -> str:
    """The flags XLA reads from XLA_FLAGS (default: the environment's): its value, or, where that
    does not start with '-', the text of the file it names (xla/parse_flags_from_env.cc)."""
    value = os.environ.get("XLA_FLAGS", "") if value is None else value
    if not value.strip() or value.lstrip()[0] == "-":
        return value
    try:
        with open(value.strip()) as fh:
            return fh.read()
    except OSError:
        return ""  # XLA itself stops with its own message when the backend starts


def merged_flags(existing: str, loop_threshold: int | None = LOOP_THRESHOLD, host_devices: int | None = None) -> str:
    """XLA_FLAGS with legjax's settings added as flags of their own, before the user's text, which
    is kept as it is (its quoting too): XLA stops reading at the first word that is not a flag, so
    ours go where it reads them. A setting the user made (in any occurrence of a flag) is left
    alone; XLA merges the entries of repeated --xla_backend_extra_options flags."""
    flags = parse_xla_flags(existing)
    if existing.strip() and existing.lstrip()[0] != "-":  # XLA_FLAGS names a file of flags: the user's to manage
        return existing.strip()
    added = []
    if loop_threshold is not None and _LOOP_OPTION not in _extra_options(flags):
        added.append(f"{_EXTRA}={_LOOP_OPTION}={loop_threshold}")
    if host_devices is not None and not any(name == _HOST_DEVICES for name, _ in flags):
        added.append(host_devices_flag(host_devices))
    return " ".join([*added, existing.strip()]).strip()


def host_devices_flag(n: int) -> str:
    """The XLA flag that splits a CPU into n XLA devices (for batches sharded over the cores)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"host_devices={n!r} must be a positive integer")
    return f"{_HOST_DEVICES}={n}"


def backend_started() -> bool:
    """Whether JAX has created its backends (after which XLA_FLAGS are no longer read)."""
    import sys

    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - a JAX without the module: assume the worst
        return True
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else bool(getattr(xla_bridge, "_backends", {}))


def configure_xla(loop_threshold: int | None = LOOP_THRESHOLD, host_devices: int | None = None, *, late: str = "raise") -> str:
    """Add legjax's XLA settings to os.environ["XLA_FLAGS"] (see the module docstring).

    loop_threshold: the loop-hoisting threshold in bytes, None to leave XLA's default.
    host_devices: on a CPU, split it into this many XLA devices (for sharded batches).
    late: what to do if JAX's backend has already started and the flags would change, since XLA
      would silently ignore them: 'raise' a RuntimeError, or 'keep' the running backend as it is
      (the command-line tools, when a program calls their `main` after its own JAX work).
    Returns the XLA_FLAGS in effect.
    """
    existing = os.environ.get("XLA_FLAGS", "")
    flags = merged_flags(existing, loop_threshold, host_devices)
    if flags != existing.strip():
        if backend_started():
            if late == "keep":
                return existing
            raise RuntimeError(
                "legjax.configure_xla() must run before the first JAX computation: XLA reads XLA_FLAGS once, when its "
                f"backend starts; call it right after `import legjax`, or set XLA_FLAGS={flags!r} in the environment"
            )
        os.environ["XLA_FLAGS"] = flags
    return flags


def loops_configured() -> bool:
    """Whether XLA_FLAGS sets the loop-hoisting threshold (legjax's or the user's own), as XLA reads it."""
    return _LOOP_OPTION in _extra_options(parse_xla_flags(xla_flags_text()))


_WARNED: set[str] = set()  # what `warn_environment` has said in this process


def warn_environment(stacklevel: int = 2) -> None:
    """Warn, once per process each, when JAX computes in float32 or XLA:CPU runs without the loop
    threshold: a rollout's results move (force peaks by up to 55 % in float32) or it runs slowly.

    Called by every rollout. stacklevel: as `warnings.warn`'s, were the caller to warn itself.
    """
    import warnings

    import jax

    if not jax.config.jax_enable_x64 and "x64" not in _WARNED:
        _WARNED.add("x64")
        warnings.warn(
            "legjax is running in float32 (jax_enable_x64 is off): force peaks move by up to 55 % against float64; "
            'call jax.config.update("jax_enable_x64", True) before anything else (the command-line tools do). '
            "This warning is given once per process",
            stacklevel=stacklevel + 1,
        )
    if "loops" not in _WARNED and jax.default_backend() == "cpu" and not loops_configured():
        _WARNED.add("loops")
        warnings.warn(
            f"XLA_FLAGS does not set {_LOOP_OPTION}: on a CPU a rollout then runs about 20× slower; call "
            "legjax.configure_xla() before the first JAX computation (the command-line tools do). "
            "This warning is given once per process",
            stacklevel=stacklevel + 1,
        )


# The persistent compilation cache (JAX's `jax_compilation_cache_dir`): a second run of a command
# loads the programs the first compiled instead of compiling them again (docs/performance.md).
CACHE_ENV = "LEGJAX_CACHE_DIR"  # where the cache lives; "off" (or LEGJAX_NO_CACHE=1) turns it off
NO_CACHE_ENV = "LEGJAX_NO_CACHE"
CACHE_MIN_COMPILE_S = 0.2  # programs that compile faster are not worth a file


def cache_directory() -> str | None:
    """The compilation cache's directory: $LEGJAX_CACHE_DIR, else JAX's own $JAX_COMPILATION_CACHE_DIR,
    else <user cache>/legjax/xla-jax<version> (<user cache> is $XDG_CACHE_HOME or ~/.cache), one
    directory per JAX version so that an upgrade starts a fresh one (JAX's own keys hold the jaxlib
    version, the backend, XLA_FLAGS and the program). None when the cache is off
    ($LEGJAX_NO_CACHE=1 or $LEGJAX_CACHE_DIR=off)."""
    if os.environ.get(NO_CACHE_ENV, "") not in ("", "0"):
        return None
    chosen = os.environ.get(CACHE_ENV)
    if chosen:
        return None if chosen == "off" else chosen
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    return versioned_cache_directory("xla")


def versioned_cache_directory(kind: str) -> str:
    """<user cache>/legjax/<kind>-jax<version> (<user cache>: $XDG_CACHE_HOME or ~/.cache): the
    commands' compilation cache ('xla') and the test suite's ('test-xla', tests/conftest.py)."""
    import jax

    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "legjax", f"{kind}-jax{jax.__version__}")


def enable_compilation_cache(directory: str | None = None) -> str | None:
    """Point JAX's persistent compilation cache at `directory` (default `cache_directory()`);
    returns the directory in use, or None when the cache is off. Call it before the first
    compilation (the command-line tools do, unless given --no-cache)."""
    import jax

    directory = directory or cache_directory()
    if directory is not None:
        try:
            os.makedirs(directory, exist_ok=True)
        except OSError:  # an unwritable cache is no reason to stop: compile as without one
            directory = None
    if directory is None:  # off, also where the environment names JAX's own cache (JAX_COMPILATION_CACHE_DIR)
        disable_compilation_cache()
        return None
    jax.config.update("jax_compilation_cache_dir", directory)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:  # the user's own JAX setting wins
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
    return directory


def disable_compilation_cache() -> None:
    """No persistent compilation cache in this process: every program compiled afresh, whatever
    JAX_COMPILATION_CACHE_DIR says (JAX reads that variable by itself)."""
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
