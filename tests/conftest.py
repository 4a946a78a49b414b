"""Strict numerics for the whole suite, as in diffrax: float64, no silent rank or dtype promotion;
and legjax's XLA settings, as the command-line tools run with them (set before JAX's backend starts,
and inherited by the commands the tests start)."""

import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

# NumPy's OpenBLAS on one thread, set before NumPy loads (here, in the xdist workers and in the
# commands the tests start): the suite's matrices are tiny, and OpenBLAS's idle threads spin on
# the cores the workers compile on (7 % of the CPU time of the NumPy-heavy reference tests).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from legjax.backend import configure_xla  # noqa: E402  (before anything starts JAX's backend)

configure_xla()
# The suite compiles with LLVM's optimisations off: the same HLO and IEEE arithmetic (values agree to
# round-off with an optimised build), at two thirds of the compile time, which is most of the suite's.
if "xla_backend_optimization_level" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_backend_optimization_level=0"
# And with XLA:CPU's elemental IR emitters instead of its newer MLIR fusion emitters: the same HLO
# (the loop is still hoisted into one function) and the same IEEE arithmetic (rollouts of every
# scheme bit for bit, gradients to 1e-13 relative), at half the compile time again (measured on a
# rollout of sp, ladrc4, rhmpc and smc's tuning gradient: 9.5 s → 5.0 s; the suite's CPU time −25 %).
# An XLA that does not know the flag would abort on it, so it is tried in a child process first;
# the xdist workers and the commands the tests start inherit the result through XLA_FLAGS.
_EMITTERS = "--xla_cpu_use_fusion_emitters=false"


def _xla_accepts(flag: str) -> bool:
    import subprocess

    env = {**os.environ, "XLA_FLAGS": flag, "JAX_PLATFORMS": "cpu", "TF_CPP_MIN_LOG_LEVEL": "3"}
    # A bare XLA:CPU client (0.4 s) where jaxlib has one, else JAX's.
    start = "try:\n from jaxlib.xla_client import make_cpu_client as start\nexcept ImportError:\n from jax import devices as start\nstart()"
    probe = subprocess.run([sys.executable, "-c", start], env=env, capture_output=True, timeout=120)
    return probe.returncode == 0


if "xla_cpu_use_fusion_emitters" not in os.environ["XLA_FLAGS"] and os.environ.get("LEGJAX_TEST_EMITTERS") != "fusion":
    if _xla_accepts(_EMITTERS):
        os.environ["XLA_FLAGS"] += " " + _EMITTERS
    else:
        os.environ["LEGJAX_TEST_EMITTERS"] = "fusion"  # this XLA has only the fusion emitters: ask once

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

sys.path.insert(0, str(Path(__file__).parent))

# Test this checkout, not another one that an editable install points at.
import legjax  # noqa: E402

_here = Path(__file__).resolve().parent.parent / "src" / "legjax"
if Path(legjax.__file__).resolve().parent != _here:
    raise RuntimeError(f"legjax is imported from {legjax.__file__}, not from {_here}: run `pip install -e .` in this checkout")


# The suite's compilation cache (JAX's persistent cache, shared by the xdist workers and the
# commands the tests start): <user cache>/legjax/test-xla-jax<version>, kept between runs so that a
# later run on the same machine loads what an earlier one compiled. JAX keys each entry by the
# program, jaxlib's version, the backend and XLA_FLAGS, so a changed program is compiled afresh. It
# is apart from the commands' own cache (~/.cache/legjax/xla-jax<version>); LEGJAX_TEST_CACHE_DIR=DIR
# moves it, LEGJAX_TEST_CACHE_DIR=off gives the run a temporary one (what a first run on a fresh
# machine pays; docs/performance.md, "The suite's compilation cache").
TEST_CACHE_ENV = "LEGJAX_TEST_CACHE_DIR"
# Bounded by this module, not by JAX's LRU option, whose every write lists and reads the whole
# directory: past PRUNE_ABOVE bytes the entries used longest ago go until PRUNE_TO is left.
PRUNE_ABOVE, PRUNE_TO = 2 * 2**30, 2**30
_CHECKED = ".legjax-checked"  # its mtime: the entries written before it were last checked whole
_ENTRY = re.compile(r".+-[0-9a-f]{64}-cache")  # JAX's name for an entry: <program>-<sha256 of its key>-cache


def _suite_cache() -> tuple[str, bool]:
    """(directory, whether it is this run's own temporary one)."""
    chosen = os.environ.get(TEST_CACHE_ENV, "")
    if chosen == "off":
        return tempfile.mkdtemp(prefix="legjax-test-jax-cache-"), True
    if chosen:
        return os.path.abspath(chosen), False  # the commands the tests start may run elsewhere
    from legjax.backend import versioned_cache_directory

    return versioned_cache_directory("test-xla"), False


def tidy_cache(directory: str) -> tuple[int, int]:
    """Remove the kept cache's entries that an interrupted write left cut short (a process killed
    while JAX wrote one, which JAX would otherwise warn about and never replace), checking those
    written since the last whole check; then, past PRUNE_ABOVE bytes, the entries used longest ago
    (by access time, which Linux's relatime refreshes at least daily; JAX leaves the mtime of an
    entry it loads alone). Only files named as JAX names its entries are touched. Returns (entries
    removed as cut short, entries removed as old)."""
    root = Path(directory)
    marker = root / _CHECKED
    since = marker.stat().st_mtime if marker.exists() else 0.0
    started = time.time()
    try:
        from jax._src.compilation_cache import decompress_executable  # JAX's own reader of an entry
    except ImportError:  # another JAX: nothing to check with
        decompress_executable = None
    entries, cut = [], 0
    for path in root.glob("*-cache"):
        if not _ENTRY.fullmatch(path.name):
            continue
        try:
            stat = path.stat()
            if decompress_executable is not None and stat.st_mtime >= since:
                decompress_executable(path.read_bytes())
        except OSError:
            continue  # gone meanwhile
        except Exception:  # noqa: BLE001 - whatever the decompressor raises on a cut-short stream
            path.unlink(missing_ok=True)
            cut += 1
            continue
        entries.append((stat.st_atime, stat.st_size, path))
    if decompress_executable is not None:  # every entry written before `started` is now known whole
        marker.touch()
        os.utime(marker, (started, started))
    total, pruned = sum(size for _, size, _ in entries), 0
    if total > PRUNE_ABOVE:
        for _, size, path in sorted(entries, key=lambda e: e[0]):
            if total <= PRUNE_TO:
                break
            path.unlink(missing_ok=True)
            total -= size
            pruned += 1
    return cut, pruned


def pytest_configure(config):
    """One JAX compilation cache for the whole run: the test processes (pytest-xdist workers, which
    inherit it) and the commands the tests start reuse what another one compiled."""
    if hasattr(config, "workerinput") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    cache, temporary = _suite_cache()
    try:
        os.makedirs(cache, exist_ok=True)
        if not temporary:
            tidy_cache(cache)
    except OSError:  # an unwritable cache directory: this run's own, as with 'off'
        cache, temporary = tempfile.mkdtemp(prefix="legjax-test-jax-cache-"), True
    if temporary:
        config._legjax_cache = cache
    os.environ["JAX_COMPILATION_CACHE_DIR"] = cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


def pytest_unconfigure(config):
    cache = getattr(config, "_legjax_cache", None)
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)


# LEGJAX_TEST_PROFILE=DIR: each test process writes DIR/<worker>.json, every program JAX compiled
# in each test (legjax.profiling.RunProfile, one phase per test id), to find where the suite's
# compile time goes (docs/performance.md, "The suite"). Off by default; it changes nothing that runs.
_PROFILE_DIR = os.environ.get("LEGJAX_TEST_PROFILE")
if _PROFILE_DIR:
    import json

    import pytest

    from legjax.profiling import RunProfile

    _profile = RunProfile()

    def pytest_sessionstart(session):
        _profile.__enter__()

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        with _profile.phase(item.nodeid):
            yield

    def pytest_sessionfinish(session, exitstatus):
        _profile.__exit__(None, None, None)
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        Path(_PROFILE_DIR).mkdir(parents=True, exist_ok=True)
        (Path(_PROFILE_DIR) / f"{worker}.json").write_text(json.dumps(_profile.to_json()))
