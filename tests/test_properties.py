"""Property-based tests of the configuration layer (hypothesis, derandomized so CI is repeatable):
random settings, valid and invalid.

Every invalid one raises a ValueError that names the field, before anything is compiled; every
valid one runs, gives finite outputs, and its `diverged` flag agrees with the trajectory.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import legjax
from legjax.rollout import DTHETA1_LIMIT, THETA1_LIMIT, _rollout

FAST = settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
RUNS = settings(max_examples=8, deadline=None, derandomize=True)

BAD_NUMBERS = st.sampled_from([0.0, -1.0, -1e-9, math.nan, math.inf, -math.inf])

# Config fields and values each of them refuses.
BAD_CONFIG = st.one_of(
    st.tuples(st.just("scheme"), st.sampled_from(["pid", "", "SMC", 3, None])),
    st.tuples(st.just("disturbance"), st.sampled_from(["gust", "Uniform", 1, None])),
    st.tuples(st.just("dt"), BAD_NUMBERS),
    st.tuples(st.just("T"), BAD_NUMBERS),
    st.tuples(st.just("T"), st.floats(1.0001, 5.0).filter(lambda T: abs(T / 1e-3 - round(T / 1e-3)) > 1e-6)),
    st.tuples(st.just("order"), st.sampled_from([0, -1, 9, 2.5, True])),
    st.tuples(st.just("leso"), st.sampled_from(["tustin", "rk4", ""])),
    st.tuples(st.just("smc_reference"), st.sampled_from(["both", "ff"])),
    st.tuples(st.just("s_min"), st.sampled_from([-0.1, 1.0, 1.5, math.nan])),
    st.tuples(st.just("saturation"), st.sampled_from(["yes", 1, 0.5])),
    st.tuples(st.just("max_delay"), st.sampled_from([-1.0, math.nan])),
)


@FAST
@given(scheme=st.sampled_from(["ladrc", "ladrc4", "sp"]), bad=BAD_CONFIG)
def test_an_invalid_config_field_is_named(scheme, bad):
    field, value = bad
    kwargs = {"scheme": scheme, "T": 2.0, field: value}
    with pytest.raises(ValueError) as err:
        legjax.Config(**kwargs)
    assert field in str(err.value) or (field == "T" and "whole number of steps" in str(err.value)), str(err.value)


# Params leaves and values each of them refuses: (path, value, the name the message must carry).
BAD_LEAVES = st.one_of(
    st.tuples(st.sampled_from(["omega_o", "omega_c", "b0", "Kf", "Delta"]), BAD_NUMBERS, st.just("gain")),
    st.tuples(st.just("sensor_delay"), st.sampled_from([-0.5, math.nan, 2.5, 40.0]), st.just("sensor_delay")),
    st.tuples(st.just("predictor_delay"), st.sampled_from([-0.5, math.inf]), st.just("predictor_delay")),
    st.tuples(st.just("torque_limit"), st.sampled_from([0.0, -200.0, math.nan]), st.just("torque_limit")),
    st.tuples(st.just("hold_time"), st.sampled_from([0.0, 1e-4, -0.1]), st.just("disturbance.hold_time")),
    st.tuples(st.just("x0"), st.sampled_from([[math.nan, 0.0], [1.5, math.inf], [1.5, 0.0, 0.0]]), st.just("x0")),
)


def _with_leaf(params, path, value):
    v = jnp.asarray(value)
    if path in legjax.LADRCSMCGains._fields:
        return params._replace(gains=params.gains._replace(**{path: v}))
    if path == "hold_time":
        return params._replace(disturbance=params.disturbance._replace(hold_time=v))
    return params._replace(**{path: v})


@FAST
@given(bad=BAD_LEAVES)
def test_an_invalid_leaf_is_named_before_anything_compiles(bad):
    path, value, name = bad
    config, params = legjax.configure("sp", T=3.0)
    params = _with_leaf(params, path, value)
    before = _rollout._cache_size()
    with pytest.raises(ValueError) as err:
        legjax.rollout(config, params)
    assert name in str(err.value) and (path in str(err.value) or path == "hold_time"), str(err.value)
    assert _rollout._cache_size() == before


def _check_run(traj, T):
    for field in legjax.Trajectory._fields:
        value = np.asarray(getattr(traj, field))
        if value.dtype.kind == "f":
            assert np.all(np.isfinite(value)), field
    theta1, dtheta1 = np.asarray(traj.theta)[:, 0], np.asarray(traj.dtheta)[:, 0]
    within = np.all(np.abs(theta1) <= THETA1_LIMIT) and np.all(np.abs(dtheta1) <= DTHETA1_LIMIT)
    assert within  # a diverged run is frozen at its last valid state
    if bool(traj.diverged):
        t_div = float(traj.t_diverged)
        assert 0.0 < t_div <= T
        k = int(round(t_div / 1e-3))
        assert np.all(theta1[k:] == theta1[k])  # frozen from there on
    else:
        assert float(traj.t_diverged) == -1.0


@RUNS
@given(
    omega_o=st.floats(0.5, 200.0), omega_c=st.floats(0.5, 100.0), b0=st.floats(1e-3, 1e3),
    Kf=st.floats(1.0, 2000.0), Delta=st.floats(0.01, 20.0), delay=st.floats(0.0, 1.0),
    amplitude=st.floats(0.0, 50.0), seed=st.integers(0, 2**32 - 1),
)  # fmt: skip
def test_valid_random_leaves_run_finite_with_a_consistent_divergence_flag(omega_o, omega_c, b0, Kf, Delta, delay, amplitude, seed):
    """One compiled ladrc4 rollout (the delayed scheme, most prone to diverge); every draw reuses it."""
    config, params = legjax.configure("ladrc4", T=2.0, delay=1.0)
    draws = {"omega_o": omega_o, "omega_c": omega_c, "b0": b0, "Kf": Kf, "Delta": Delta}
    gains = params.gains._replace(**{k: jnp.asarray(v) for k, v in draws.items()})
    params = params._replace(gains=gains, sensor_delay=jnp.asarray(delay), predictor_delay=jnp.asarray(delay),
                             disturbance=params.disturbance._replace(amplitude=jnp.asarray([amplitude, amplitude])))  # fmt: skip
    traj = legjax.rollout(config, params, jax.random.PRNGKey(seed))
    _check_run(traj, config.T)
    metrics = legjax.metrics_to_json(legjax.compute_metrics(traj, config.dt))
    assert all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))


@settings(max_examples=4, deadline=None, derandomize=True)
@given(scheme=st.sampled_from(legjax.SCHEMES), disturbance=st.sampled_from(legjax.DISTURBANCES),
       T=st.sampled_from([0.5, 1.0]), seed=st.integers(0, 2**32 - 1))  # fmt: skip
def test_valid_random_configs_run_finite(scheme, disturbance, T, seed):
    options = {"delay": 0.4} if scheme in ("ladrc4", "sp") else {}
    run = legjax.run(scheme, disturbance=disturbance, T=T, seed=seed, **options)
    _check_run(run.trajectory, T)
    assert run.trajectory.theta.shape == (round(T / 1e-3) + 1, 2)


DESTABILISING = {"mpc": {"k1": 1e8}, "smc": {"Delta": 1e5}, "ladrc": {"omega_c": 1e4}, "ladrc4": {"omega_c": 1e4}, "sp": {"omega_o": 1e4}}


# rhmpc is left out: its QP bounds every command by ±torque_limit, so no weight makes the controls
# overflow, and no weights are known that drive the leg out of the valid region within 3 s.
@pytest.mark.parametrize("scheme", [s for s in legjax.SCHEMES if s != "rhmpc"])
def test_destabilising_gains_finish_flagged_finite_and_the_metrics_say_so(scheme):
    """T = 3 s with the scheme's defaults: the rollouts test_against_reference compiles."""
    config, params = legjax.configure(scheme, T=3.0)
    gains = params.gains._replace(**{k: jnp.asarray(v) for k, v in DESTABILISING[scheme].items()})
    traj = legjax.rollout(config, params._replace(gains=gains), jax.random.PRNGKey(7))
    assert bool(traj.diverged)
    _check_run(traj, config.T)
    metrics = legjax.metrics_to_json(legjax.compute_metrics(traj, config.dt))
    assert metrics["diverged"] and 0.0 < metrics["t_diverged"] <= config.T
    assert all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))
