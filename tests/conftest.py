"""Strict numerics for the whole suite, as in diffrax: float64, no silent rank or dtype promotion;
and legjax's XLA settings, as the command-line tools run with them (set before JAX's backend starts,
and inherited by the commands the tests start)."""

import os
import shutil
import sys
import tempfile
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


def pytest_configure(config):
    """One JAX compilation cache for the whole run: the test processes (pytest-xdist workers, which
    inherit it) and the commands the tests start reuse what another one compiled."""
    if hasattr(config, "workerinput") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    config._legjax_cache = tempfile.mkdtemp(prefix="legjax-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = config._legjax_cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    jax.config.update("jax_compilation_cache_dir", config._legjax_cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def pytest_unconfigure(config):
    cache = getattr(config, "_legjax_cache", None)
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)
