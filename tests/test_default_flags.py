"""The build users get: golden cases, a tuning gradient and sincos under the users' XLA flags.

The suite compiles with LLVM's optimisations off and XLA:CPU's elemental emitters
(tests/conftest.py), for compile time; the command-line tools and `legjax.configure_xla` use
neither. These checks run in one child process whose XLA_FLAGS are legjax's own alone (what
`configure_xla` adds to an empty environment), so the optimised build and the fusion emitters are
the ones under test.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_golden import GOLDEN, SEED, T, assert_matches

CASES = ("smc/uniform", "sp/uniform", "ladrc/step")
CHILD = r"""
import json, os, sys
from legjax.backend import configure_xla
configure_xla()
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import legjax
from legjax.trig import sincos
from legjax.tuning import TuneOptions, Tuner

T, seed, cases = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
out = {"flags": os.environ["XLA_FLAGS"], "cases": {}}
for case in cases:
    scheme, disturbance = case.split("/")
    out["cases"][case] = legjax.run(scheme, disturbance=disturbance, T=T, seed=seed).metrics
x = np.random.default_rng(0).uniform(-100.0, 100.0, 200_000)
s, c = (np.asarray(v) for v in jax.jit(sincos)(jnp.asarray(x)))
ulps = lambda a, b: float(np.max(np.abs(a - b) / np.spacing(np.abs(b))))
out["sincos_ulps"] = max(ulps(s, np.sin(x)), ulps(c, np.cos(x)))
# The tuner's forward-mode gradient of smc's loss against a central difference along it.
tuner = Tuner(TuneOptions("smc", T=0.5, short_T=0.5, short_steps=0, steps=1, batch=2))
objective = tuner.objective(0)
phi = tuner.space.encode(tuner.params.gains)
grad, _ = objective(phi)
direction = grad / jnp.linalg.norm(grad)
h = 1e-5
plus, minus = np.asarray(objective.losses(jnp.stack([phi + h * direction, phi - h * direction]))["loss"])
fd = (float(plus) - float(minus)) / (2 * h)
out["gradient"] = {"directional": float(grad @ direction), "central_difference": fd}
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def child() -> dict:
    from legjax.backend import LOOP_THRESHOLD, merged_flags

    env = {**os.environ, "XLA_FLAGS": merged_flags("", LOOP_THRESHOLD, None)}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(T), str(SEED), *CASES], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_child_runs_the_users_flags(child):
    flags = child["flags"]
    assert "xla_cpu_small_while_loop_byte_threshold" in flags  # legjax's own
    assert "xla_backend_optimization_level" not in flags and "xla_cpu_use_fusion_emitters" not in flags


@pytest.mark.parametrize("case", CASES)
def test_golden_cases_hold_in_the_optimised_build(child, case):
    golden = json.loads(Path(GOLDEN).read_text())
    assert_matches(golden["cases"][case], child["cases"][case])


def test_sincos_is_within_an_ulp_in_the_optimised_build(child):
    assert child["sincos_ulps"] <= 1.0  # |x| ≤ 100 rad: 1 ulp, as tests/test_trig.py asks of the suite's build


def test_the_tuning_gradient_holds_in_the_optimised_build(child):
    g = child["gradient"]
    assert g["directional"] == pytest.approx(g["central_difference"], rel=1e-6)
    assert np.isfinite(g["directional"]) and g["directional"] > 0.0
