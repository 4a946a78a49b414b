"""legjax's XLA settings: merged into the user's XLA_FLAGS, refused once too late, and in effect in
the compiled programs of every command (read from XLA's own dump, not from timings)."""

import json
import os
import subprocess
import sys

import pytest

from legjax.backend import LOOP_THRESHOLD, configure_xla, host_devices_flag, loops_configured, merged_flags, parse_xla_flags

OPTION = "xla_cpu_small_while_loop_byte_threshold"


def test_flags_are_appended_and_the_users_own_are_kept():
    assert merged_flags("") == f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD}"
    assert merged_flags("--xla_dump_to=/tmp/x") == f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD} --xla_dump_to=/tmp/x"
    # Another backend option of the user's: ours goes in a flag of its own (XLA merges the entries
    # of every occurrence: checked with XLA's dump, the threshold holds in either order).
    assert merged_flags("--xla_backend_extra_options=a=1") == f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD} --xla_backend_extra_options=a=1"
    # Ours go first: XLA stops reading at the first word that is not a flag.
    assert merged_flags("--a=1 junk --b=2", host_devices=4).startswith(f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD} --xla_force_host")
    # The user's threshold in a second occurrence of the flag is found; a quoted value keeps its spaces.
    theirs = f"--xla_backend_extra_options=a=1 --xla_backend_extra_options={OPTION}=7"
    assert merged_flags(theirs) == theirs
    quoted = '--xla_dump_to="/tmp/my dump" --xla_dump_hlo_as_text'
    assert merged_flags(quoted) == f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD} {quoted}"
    # A name that merely contains the option is not the option.
    assert merged_flags(f"--xla_dump_to=/tmp/{OPTION}").startswith(f"--xla_backend_extra_options={OPTION}={LOOP_THRESHOLD}")
    mine = f"--xla_backend_extra_options={OPTION}=5 --xla_force_host_platform_device_count=3"
    assert merged_flags(mine, host_devices=2) == mine  # the user's threshold and device count stand
    assert merged_flags("", loop_threshold=None, host_devices=2) == "--xla_force_host_platform_device_count=2"


def test_xla_flags_are_read_as_xla_reads_them():
    """xla/parse_flags_from_env.cc's ParseArgvFromString: quoted values, repeated flags, bare flags,
    and nothing after the first word that is not a flag."""
    text = """--a=1 --b="x \\"y\\" z" --c --d='q r' --a=2 stop --e=3"""
    assert parse_xla_flags(text) == [("--a", "1"), ("--b", 'x "y" z'), ("--c", None), ("--d", "q r"), ("--a", "2")]
    assert parse_xla_flags("/etc/xla_flags.txt") == []  # a file of flags


def test_loops_configured_reads_the_option_not_a_substring(monkeypatch, tmp_path):
    monkeypatch.setenv("XLA_FLAGS", f"--xla_dump_to=/tmp/{OPTION}")
    assert not loops_configured()
    flags = tmp_path / "xla_flags.txt"  # XLA_FLAGS may name a file of flags, which XLA reads
    flags.write_text(f"--xla_backend_extra_options={OPTION}=9\n")
    monkeypatch.setenv("XLA_FLAGS", str(flags))
    assert loops_configured() and merged_flags(str(flags)) == str(flags)
    monkeypatch.setenv("XLA_FLAGS", f"--xla_backend_extra_options=a=1 --xla_backend_extra_options={OPTION}=9")
    assert loops_configured()


def test_one_helper_makes_the_host_device_flag():
    assert host_devices_flag(3) == "--xla_force_host_platform_device_count=3"
    assert merged_flags("--xla_dump_to=/tmp/x", loop_threshold=None, host_devices=3) == f"{host_devices_flag(3)} --xla_dump_to=/tmp/x"
    # what `python -m legjax.bench.threshold` gives each child: the threshold under test and a device per core
    assert merged_flags("", 1024, 2) == f"--xla_backend_extra_options={OPTION}=1024 --xla_force_host_platform_device_count=2"
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="host_devices="):
            host_devices_flag(bad)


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
    # --no-cache: compiled here, not loaded from the suite's cache (whose keys leave out the dump flags), so XLA dumps it.
    argv = COMMANDS[name] + ["--no-cache"] + (["--out", str(tmp_path / "out")] if name != "simulate" else [])
    proc = subprocess.run([sys.executable, "-m", *argv], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    programs = [p.read_text() for p in dump.glob("*cpu_after_optimizations.txt")]
    loops = [p for p in programs if "known_trip_count" in p and "_rollout" in p]  # the rollout's scan
    assert loops, sorted(p.name for p in dump.iterdir())[:20]  # the user's dump flag was kept
    assert any('xla_cpu_small_call="true"' in p for p in loops)


# Without x64 and without legjax's XLA settings: two rollouts from two lines, then rollout_metrics;
# then, as if in a new process, rollout_metrics alone, twice (traced, not compiled: it warns all the same).
_FLOAT32 = """
import json, warnings
import jax
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")  # Python's own per-line registry would hide repeats: the once is legjax's
    import legjax
    config, params = legjax.configure("smc", T=0.002, disturbance="none")
    first = legjax.rollout(config, params)  # line 8
    legjax.rollout(config, params)
    jax.eval_shape(lambda: legjax.rollout_metrics(config, params))
legjax.backend._WARNED.clear()
with warnings.catch_warnings(record=True) as again:
    warnings.simplefilter("always")
    for _ in range(2):
        jax.eval_shape(lambda: legjax.rollout_metrics(config, params))
def said(ws):
    return [(str(w.message), w.filename, w.lineno) for w in ws if "legjax" in str(w.message) or "XLA_FLAGS" in str(w.message)]
print(json.dumps({"said": said(caught), "metrics_alone": said(again), "dtype": str(first.theta.dtype)}))
"""


def test_float32_and_missing_xla_settings_are_each_said_once_per_process():
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_backend_optimization_level=0"}  # no loop threshold
    proc = subprocess.run([sys.executable, "-c", _FLOAT32], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["dtype"] == "float32"
    for said in (out["said"], out["metrics_alone"]):
        float32 = [w for w in said if "float32" in w[0]]
        loops = [w for w in said if OPTION in w[0]]
        assert len(float32) == 1 and len(loops) == 1 and len(said) == 2, said
    message, filename, lineno = [w for w in out["said"] if "float32" in w[0]][0]
    assert "jax_enable_x64 is off" in message and 'jax.config.update("jax_enable_x64", True)' in message and "once per process" in message
    assert (filename, lineno) == ("<string>", 8)  # the caller's line, not legjax's
    assert "legjax.configure_xla()" in [w for w in out["said"] if OPTION in w[0]][0][0]


def test_sharded_vmap_maps_over_the_devices_and_replicates_shared_arguments():
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import PartitionSpec

    from legjax.sharding import sharded_vmap

    def one(x, y, shared):
        return {"sum": x + y * shared, "first": x[0]}

    n = len(jax.devices())
    x, y = jnp.arange(4.0 * n).reshape(2 * n, 2), jnp.ones((2 * n, 2))
    out = sharded_vmap(one, in_axes=(0, 0, None))(x, y, jnp.asarray(3.0))
    np.testing.assert_array_equal(out["sum"], x + 3.0 * y)
    np.testing.assert_array_equal(out["first"], x[:, 0])
    assert out["sum"].sharding.spec == PartitionSpec("batch")
    both = sharded_vmap(lambda a, b: a * b, devices=jax.devices()[:1])(x, y)  # in_axes=0: every argument mapped
    np.testing.assert_array_equal(both, x * y)
    for bad in (1, (0, 1), None):
        with pytest.raises(ValueError, match="in_axes"):
            sharded_vmap(one, in_axes=bad)
