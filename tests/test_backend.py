"""legjax's XLA settings: merged into the user's XLA_FLAGS, refused once too late, and in effect in
the compiled programs of every command (read from XLA's own dump, not from timings)."""

import os
import subprocess
import sys

import pytest

from legjax.backend import LOOP_THRESHOLD, configure_xla, merged_flags

OPTION = "xla_cpu_small_while_loop_byte_threshold"


def test_flags_are_appended_and_the_users_own_are_kept():
    assert merged_flags("") == f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD}"
    assert merged_flags("--xla_dump_to=/tmp/x") == f"--xla_dump_to=/tmp/x --xla_backend_extra_options={OPTION}={LOOP_THRESHOLD}"
    # Another backend option of the user's: ours joins it in the same flag, which XLA reads once.
    assert merged_flags("--xla_backend_extra_options=a=1") == f"--xla_backend_extra_options=a=1,{OPTION}={LOOP_THRESHOLD}"
    mine = f"--xla_backend_extra_options={OPTION}=5 --xla_force_host_platform_device_count=3"
    assert merged_flags(mine, host_devices=2) == mine  # the user's threshold and device count stand
    assert merged_flags("", loop_threshold=None, host_devices=2) == "--xla_force_host_platform_device_count=2"


def test_too_late_is_an_error_not_a_silent_no_op():
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()  # the backend is running (conftest configured it before)
    assert configure_xla() == os.environ["XLA_FLAGS"]  # nothing to change: fine
    with pytest.raises(RuntimeError, match="before the first JAX computation"):
        configure_xla(host_devices=7)
    assert "device_count=7" not in os.environ["XLA_FLAGS"]
    assert configure_xla(host_devices=7, late="keep") == os.environ["XLA_FLAGS"]


COMMANDS = {
    "simulate": ["legjax.simulate", "--scheme", "smc", "--T", "0.05"],
    "mc": ["legjax.mc", "--scheme", "smc", "--n", "2", "--T", "0.05", "--quiet"],
    "tune": ["legjax.tune", "--scheme", "smc", "--T", "0.05", "--short-T", "0.05", "--short-steps", "0", "--steps", "1",
             "--batch", "1", "--test", "1", "--starts", "1", "--no-conditions", "--quiet"],
}  # fmt: skip


@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_compiles_its_rollout_loop_as_one_function(tmp_path, name):
    """With the user's own XLA_FLAGS (a dump directory), the command adds the loop threshold, and
    XLA marks the rollout's while loop as hoisted into one function (`xla_cpu_small_call`)."""
    dump = tmp_path / "dump"
    # The suite's LLVM level (conftest) beside the user's dump: the hoisting is an HLO pass, unaffected.
    flags = f"--xla_dump_to={dump} --xla_dump_hlo_as_text --xla_backend_optimization_level=0"
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    argv = COMMANDS[name] + (["--out", str(tmp_path / "out")] if name != "simulate" else [])
    proc = subprocess.run([sys.executable, "-m", *argv], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    programs = [p.read_text() for p in dump.glob("*cpu_after_optimizations.txt")]
    loops = [p for p in programs if "known_trip_count" in p and "_rollout" in p]  # the rollout's scan
    assert loops, sorted(p.name for p in dump.iterdir())[:20]  # the user's dump flag was kept
    assert any('xla_cpu_small_call="true"' in p for p in loops)
