"""`legjax.profiling` sees every program compiled in a phase (name, shapes, seconds) and nothing
else; the persistent compilation cache lives where `cache_directory` says, is filled by a first
compilation and is left alone with --no-cache (LEGJAX_NO_CACHE)."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from legjax.backend import cache_directory
from legjax.profiling import RunProfile


def test_profile_records_each_program_once_in_its_phase():
    def wobble(x, y):
        return jnp.sin(x) @ y + 1.0

    f = jax.jit(wobble)
    x, y = jnp.ones((3, 4)), jnp.ones((4, 5))
    with RunProfile() as prof:
        with prof.phase("first"):
            f(x, y).block_until_ready()
        with prof.phase("again"):  # the same shapes: nothing compiles
            f(x, y).block_until_ready()
        with prof.phase("new shapes"):
            f(jnp.ones((2, 4)), y).block_until_ready()
    mine = [p for p in prof.programs if p.name == "wobble"]
    assert [p.phase for p in mine] == ["first", "new shapes"]
    assert all(p.compile_s > 0 and p.trace_s > 0 for p in mine)
    assert "float64[3,4]" in mine[0].shapes and "float64[2,4]" in mine[1].shapes
    assert set(prof.phases) == {"first", "again", "new shapes"}
    rows = {line.split()[0]: line.split() for line in prof.table().splitlines()[1:4]}
    assert rows["first"][2] == "1" and rows["again"][2] == "0"  # the phase table counts the programs
    # Outside the context nothing is recorded.
    before = len(prof.programs)
    jax.jit(lambda v: v * 3.0)(x).block_until_ready()
    assert len(prof.programs) == before


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"LEGJAX_CACHE_DIR": "/somewhere/else"}, "/somewhere/else"),
        ({"LEGJAX_CACHE_DIR": "off"}, None),
        ({"LEGJAX_NO_CACHE": "1", "LEGJAX_CACHE_DIR": "/x"}, None),
        ({"JAX_COMPILATION_CACHE_DIR": "/jax/own"}, "/jax/own"),
        ({"JAX_COMPILATION_CACHE_DIR": "/jax/own", "LEGJAX_CACHE_DIR": "/mine"}, "/mine"),
        ({"XDG_CACHE_HOME": "/xdg"}, f"/xdg/legjax/xla-jax{jax.__version__}"),
    ],
)
def test_cache_directory(monkeypatch, env, expected):
    for name in ("LEGJAX_CACHE_DIR", "LEGJAX_NO_CACHE", "XDG_CACHE_HOME", "JAX_COMPILATION_CACHE_DIR"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert cache_directory() == expected


_COMPILE = """
import sys
from legjax._cli import start_jax
start_jax(cache=sys.argv[1] == "cache")
import jax, jax.numpy as jnp
jax.jit(lambda x: jnp.linalg.solve(x @ x.T + jnp.eye(40), x).sum())(jnp.ones((40, 40))).block_until_ready()
"""


def test_commands_fill_the_cache_unless_told_not_to(tmp_path):
    env = {**os.environ, "LEGJAX_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("LEGJAX_NO_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the suite's own cache (conftest)

    def files():
        root = tmp_path / "cache"
        return sorted(p.name for p in root.rglob("*") if p.is_file()) if root.exists() else []

    # A program compiling in under the cache's threshold would not be stored: lower it for the check.
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    subprocess.run([sys.executable, "-c", _COMPILE, "off"], env=env, check=True)
    assert files() == []
    # Off is off, also where the environment names JAX's own cache, which JAX reads by itself:
    # with --no-cache (start_jax(cache=False)) and with LEGJAX_NO_CACHE or LEGJAX_CACHE_DIR=off.
    jax_own = {**env, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache")}
    jax_own.pop("LEGJAX_CACHE_DIR")
    for told in ({}, {"LEGJAX_NO_CACHE": "1"}, {"LEGJAX_CACHE_DIR": "off"}):
        subprocess.run([sys.executable, "-c", _COMPILE, "cache" if told else "off"], env={**jax_own, **told}, check=True)
        assert files() == [], told
    subprocess.run([sys.executable, "-c", _COMPILE + "\nassert jax.config.jax_compilation_cache_dir", "cache"], env=env, check=True)
    assert files(), "the first compilation wrote nothing to the cache"
