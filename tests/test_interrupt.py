"""A real tuning process killed with SIGINT and with SIGKILL at a random point, then resumed, ends
with the same gains.json as an uninterrupted run (but for its timestamp, run time and command
line), and never leaves a half-written file behind.

The processes share one JAX persistent compilation cache, so only the first of them compiles.
"""

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

ARGS = ["--scheme", "smc", "--T", "0.5", "--short-T", "0.5", "--short-steps", "0", "--steps", "20", "--batch", "1", "--test", "1",
        "--checkpoint-every", "1", "--quiet"]  # fmt: skip


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.mktemp("jax-cache")
    out = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return out


def _tune(argv, env, **kw):
    return subprocess.Popen([sys.executable, "-m", "legjax.tune", *argv], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)  # fmt: skip


def _complete(directory, temporaries_allowed=False):
    """Every file a user would see is whole (the JSON files parse). A SIGKILL during a write can
    leave that write's hidden temporary file beside it, which --resume removes."""
    for path in directory.iterdir():
        if path.name.startswith("."):
            assert temporaries_allowed, f"temporary file left: {path.name}"
            continue
        if path.suffix == ".json":
            json.loads(path.read_text())


@pytest.fixture(scope="module")
def reference(tmp_path_factory, env):
    out = tmp_path_factory.mktemp("full") / "run"
    proc = _tune([*ARGS, "--out", str(out)], env)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return _gains_file(out)


# What gains.json may differ in between two runs of the same command: when, how long, and where.
VOLATILE = ("created", "elapsed_s", "command")


def _gains_file(out):
    data = json.loads((out / "gains.json").read_text())
    return {k: v for k, v in data.items() if k not in VOLATILE}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_killed_and_resumed_gives_the_uninterrupted_gains(tmp_path, env, reference, sig):
    out = tmp_path / "run"
    rng = random.Random(sig)
    proc = _tune([*ARGS, "--out", str(out)], env)
    deadline = time.monotonic() + 240
    while not list(out.glob("checkpoint-*.json")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(rng.uniform(0.0, 0.15))  # somewhere in the steps that follow
    if proc.poll() is not None:
        pytest.fail(f"the run finished before it could be interrupted: {proc.communicate()[1][-500:]}")
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    if sig == signal.SIGINT:
        assert "continue with --resume" in err and "Traceback" not in err, err
    assert not (out / "gains.json").exists()
    _complete(out, temporaries_allowed=sig == signal.SIGKILL)
    resumed = _tune(["--resume", str(out), "--quiet"], env)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    _complete(out)
    assert _gains_file(out) == reference  # gains, losses, seeds, history length: bit for bit
