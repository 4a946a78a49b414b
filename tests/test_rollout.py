"""Properties of the rollout: convergence in dt, determinism, gradients, recompilation, vmap, divergence."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import legjax
from legjax.rollout import _rollout


def _loss(config, params, key):
    m = legjax.rollout_metrics(config, params, key)
    return m["ise_theta1"] + 1e-3 * m["ise_f"] + 1e-6 * m["ise_f_unmasked"], m


def test_first_order_convergence_in_dt():
    """Zero-order-held control makes the scheme first order: halving dt halves the change in θ1."""
    changes = []
    theta = {}
    for dt in (4e-3, 2e-3, 1e-3, 5e-4):
        config, params = legjax.configure("smc", disturbance="none", T=10.0, dt=dt)
        theta[dt] = np.asarray(legjax.rollout(config, params).theta[:, 0])
    for coarse, fine in ((4e-3, 2e-3), (2e-3, 1e-3), (1e-3, 5e-4)):
        changes.append(np.max(np.abs(theta[coarse] - theta[fine][::2])))
    ratios = np.array(changes[:-1]) / np.array(changes[1:])
    np.testing.assert_allclose(ratios, 2.0, rtol=0.05)
    assert changes[-1] < 1e-3  # the change from halving dt = 1 ms


def test_ise_theta2_is_four_times_ise_theta1():
    """e_θ2 = −2 e_θ1 on the constraint (MODEL.md §7)."""
    m = legjax.run("ladrc", T=5.0).metrics
    np.testing.assert_allclose(m["ise_theta2"], 4 * m["ise_theta1"], rtol=1e-12)
    np.testing.assert_allclose(m["iae_theta2"], 2 * m["iae_theta1"], rtol=1e-12)


def test_metrics_against_numpy():
    run = legjax.run("smc", T=5.0, seed=3)
    traj, m = run.trajectory, run.metrics
    e1 = np.asarray(traj.theta_ref[:, 0] - traj.theta[:, 0])
    e_f = np.asarray(traj.f_ref - traj.f)
    regular = np.asarray(traj.regular)
    np.testing.assert_allclose(m["ise_theta1"], np.sum(e1[:-1] ** 2) * 1e-3, rtol=1e-12)
    np.testing.assert_allclose(m["ise_f"], np.sum((e_f**2 * regular)[:-1]) * 1e-3, rtol=1e-12)
    i = np.argmax(np.where(regular, np.abs(e_f), -1))
    np.testing.assert_allclose(m["peak_ef"], abs(e_f[i]))
    np.testing.assert_allclose(m["error_rate_ef"], 100 * abs(e_f[i]) / abs(float(traj.f[i])))
    np.testing.assert_allclose(m["masked_fraction"], 1 - regular.mean())
    assert regular.mean() < 1.0  # the reference crossed the singularity within 5 s
    np.testing.assert_allclose(np.asarray(traj.regular), np.abs(np.sin(np.asarray(traj.theta[:, 0]))) >= 0.05)


def test_same_key_same_trajectory_different_keys_differ():
    config, params = legjax.configure("sp", disturbance="uniform", T=3.0)
    a = legjax.rollout(config, params, jax.random.PRNGKey(1))
    b = legjax.rollout(config, params, jax.random.PRNGKey(1))
    c = legjax.rollout(config, params, jax.random.PRNGKey(2))
    for field in ("theta", "f", "tau", "d"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)))
    assert np.max(np.abs(np.asarray(a.d) - np.asarray(c.d))) > 0.1
    assert np.max(np.abs(np.asarray(a.theta) - np.asarray(c.theta))) > 0


def test_uniform_disturbance_statistics():
    """Each joint independently U(−1, 1), held for 0.1 s (100 samples), MODEL.md §4."""
    run = legjax.run("smc", disturbance="uniform", T=30.0, seed=5)
    d = np.asarray(run.trajectory.d)[:-1]
    held = d.reshape(300, 100, 2)
    assert np.all(held == held[:, :1, :])  # constant within each 0.1 s interval
    draws = held[:, 0, :]
    assert np.all(np.abs(draws) <= 1.0)
    assert abs(draws.mean()) < 0.1 and abs(draws.var() - 1 / 3) < 0.05
    assert abs(np.corrcoef(draws[:, 0], draws[:, 1])[0, 1]) < 0.2
    assert len(np.unique(draws[:, 0])) == 300


def test_step_disturbance_starts_at_one_second():
    d = np.asarray(legjax.run("smc", disturbance="step", T=2.0).trajectory.d)
    assert np.all(d[:1000] == 0.0) and np.all(d[1000:] == 1.0)


def test_vmap_over_keys_equals_separate_rollouts():
    config, params = legjax.configure("smc", disturbance="uniform", T=2.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    batch = jax.vmap(lambda k: legjax.rollout(config, params, k))(keys)
    for i in range(3):
        single = legjax.rollout(config, params, keys[i])
        np.testing.assert_allclose(np.asarray(batch.theta[i]), np.asarray(single.theta), rtol=0, atol=1e-13)


def test_vmap_over_gains_and_delay():
    config, params = legjax.configure("ladrc4", T=3.0)
    delays = jnp.asarray([0.5, 1.0, 1.5])
    batch = jax.vmap(lambda D: legjax.rollout(config, params._replace(sensor_delay=D)).measurement)(delays)
    for i, D in enumerate(np.asarray(delays)):
        single = legjax.rollout(config, params._replace(sensor_delay=jnp.asarray(D))).measurement
        np.testing.assert_allclose(np.asarray(batch[i]), np.asarray(single), atol=1e-12)


def test_fractional_delay_is_continuous_in_the_delay():
    config, params = legjax.configure("ladrc4", T=3.0)

    def metric(D):
        return legjax.compute_metrics(legjax.rollout(config, params._replace(sensor_delay=D)), config.dt)["ise_theta1"]

    ise = jax.jit(metric)  # the metrics compiled with the rollout, not run op by op (here and below)
    base = float(ise(jnp.asarray(1.0)))
    near = float(ise(jnp.asarray(1.0 + 1e-7)))
    assert abs(near - base) < 1e-4 * abs(base)
    g = float(jax.jit(jax.grad(metric))(jnp.asarray(1.0003)))
    fd = (float(ise(jnp.asarray(1.0003 + 1e-7))) - float(ise(jnp.asarray(1.0003 - 1e-7)))) / 2e-7
    np.testing.assert_allclose(g, fd, rtol=1e-4)


# The horizon covers the first crossing of sin θ1 = 0 for every scheme under Table 2 gains.
GRADIENT_T = 4.6


# rhmpc's gradient across the singularity, with its check against central differences, is in
# tests/test_rhmpc.py (one compile of its reverse mode through the QPs serves both).
@pytest.mark.parametrize("scheme", [s for s in legjax.SCHEMES if s != "rhmpc"])
def test_gradients_are_finite_across_the_singularity(scheme):
    config, params = legjax.configure(scheme, T=GRADIENT_T, delay=1.0 if scheme in ("ladrc4", "sp") else None)
    grads, metrics = jax.jit(jax.grad(_loss, argnums=1, has_aux=True), static_argnums=0)(config, params, jax.random.PRNGKey(0))
    assert float(metrics["masked_fraction"]) > 0  # the run does cross the singular set
    names = {".".join(str(getattr(k, "name", k)) for k in path): leaf for path, leaf in jax.tree_util.tree_leaves_with_path(grads)}
    for name, leaf in names.items():
        assert np.all(np.isfinite(np.asarray(leaf))), name
    gains = grads.gains._asdict()
    # Every gain influences the loss (none is accidentally cut off from the graph).
    for name, leaf in gains.items():
        if name == "k3" or name == "z0":
            continue
        if name == "k_pv" and scheme != "sp":  # the Smith predictor's output weight: no predictor, no influence
            assert float(leaf) == 0.0
            continue
        if name == "Ki" and config.force_law != "integral":  # the integral force gain: unused by Eq. (19)'s law
            assert float(leaf) == 0.0
            continue
        if name == "Tf" and not config.smith_filter:  # the Smith filter's time constant: no filter, no influence
            assert float(leaf) == 0.0
            continue
        assert np.any(np.asarray(leaf) != 0.0), name


@pytest.mark.parametrize("scheme", ["smc", "sp"])
def test_gradient_matches_central_differences(scheme):
    config, params = legjax.configure(scheme, T=1.0, delay=0.3 if scheme == "sp" else None, saturation=False)
    key = jax.random.PRNGKey(0)

    def metric(config, params, key):  # smooth in the gains (the force mask switches samples in and out)
        return legjax.compute_metrics(legjax.rollout(config, params, key), config.dt)["ise_theta1"]

    ise = jax.jit(metric, static_argnums=0)
    g = jax.jit(jax.grad(metric, argnums=1), static_argnums=0)(config, params, key).gains
    direction = jax.tree_util.tree_map(lambda x: jnp.ones_like(x) * 0.01 * jnp.abs(x).mean(), params.gains)
    h = 1e-4

    def shifted(s):
        gains = jax.tree_util.tree_map(lambda x, v: x + s * v, params.gains, direction)
        return float(ise(config, params._replace(gains=gains), key))

    fd = (shifted(h) - shifted(-h)) / (2 * h)
    ad = sum(float(jnp.sum(a * v)) for a, v in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(direction)))
    np.testing.assert_allclose(ad, fd, rtol=1e-6)


def test_new_gain_values_do_not_recompile():
    config, params = legjax.configure("ladrc", T=1.0)
    legjax.rollout(config, params)
    size = _rollout._cache_size()
    other = params._replace(gains=params.gains._replace(omega_o=jnp.asarray(11.0), Kf=jnp.asarray(90.0)))
    other = other._replace(plant=other.plant._replace(p=other.plant.p * 1.1), sensor_delay=jnp.asarray(0.0))
    a = legjax.rollout(config, other)
    assert _rollout._cache_size() == size
    traces = []

    @jax.jit
    def loss(gains):
        traces.append(None)
        return _loss(config, params._replace(gains=gains), jax.random.PRNGKey(0))[0]

    # In a jit of one's own, jnp.asarray(11.0) is weakly typed and the defaults are not, which is a
    # second trace; new values of the leaves' own type are not.
    values = params.gains._replace(omega_o=jnp.full_like(params.gains.omega_o, 11.0), Kf=jnp.full_like(params.gains.Kf, 90.0))
    loss(params.gains)
    loss(values)
    assert len(traces) == 1
    assert float(loss(values)) != float(loss(params.gains))
    assert not bool(a.diverged)


def test_leso_discretization_does_not_change_results_at_1ms():
    """Exact zero-order hold versus forward Euler for the LESO (MODEL.md §6): at 1 ms the ISE of θ1
    agrees within 1 %, and the gap is Euler's first-order error (it halves with dt)."""
    gaps = []
    for dt in (1e-3, 5e-4):
        runs = {leso: legjax.run("ladrc", leso=leso, T=10.0, dt=dt) for leso in ("zoh", "euler")}
        theta = {leso: np.asarray(r.trajectory.theta[:, 0]) for leso, r in runs.items()}
        gaps.append(np.max(np.abs(theta["zoh"] - theta["euler"])))
        if dt == 1e-3:
            ise = {leso: r.metrics["ise_theta1"] for leso, r in runs.items()}
            assert abs(ise["zoh"] - ise["euler"]) < 0.01 * ise["zoh"]
    np.testing.assert_allclose(gaps[0] / gaps[1], 2.0, rtol=0.1)


def test_diverging_run_finishes_flagged_and_finite():
    """Without a predictor the 2 s sensor delay destabilises the fourth-order LADRC-SMC (claim C4)."""
    run = legjax.run("ladrc4", T=30.0)
    traj = run.trajectory
    assert run.metrics["diverged"] and 10.0 < run.metrics["t_diverged"] < 30.0
    for field in legjax.Trajectory._fields:
        value = np.asarray(getattr(traj, field))
        if value.dtype.kind == "f":
            assert np.all(np.isfinite(value)), field
    assert all(math.isfinite(v) for k, v in run.metrics.items() if isinstance(v, float))
    # Frozen from the divergence on.
    k = int(round(run.metrics["t_diverged"] / 1e-3))
    assert np.all(np.asarray(traj.theta[k:]) == np.asarray(traj.theta[k]))


def test_a_destabilising_gain_diverges_with_finite_outputs():
    config, params = legjax.configure("ladrc", T=5.0)
    params = params._replace(gains=params.gains._replace(b0=jnp.asarray(1e-3)))
    traj = legjax.rollout(config, params)
    assert bool(traj.diverged)
    assert all(np.all(np.isfinite(np.asarray(getattr(traj, f)))) for f in ("theta", "dtheta", "f", "tau", "tau_applied"))


def test_smith_predictor_removes_the_delay_from_the_loop():
    """With a perfect oracle predictor the LESO sees S(θ1) undelayed: sp with D = 2 s equals sp with D = 0."""
    config, params = legjax.configure("sp", T=6.0)
    delayed = legjax.rollout(config, params)
    undelayed = legjax.rollout(config, params._replace(sensor_delay=jnp.asarray(0.0), predictor_delay=jnp.asarray(0.0)))
    np.testing.assert_allclose(np.asarray(delayed.theta), np.asarray(undelayed.theta), atol=1e-12)
    ladrc4 = legjax.rollout(legjax.Config("ladrc4", T=6.0), params)
    assert np.max(np.abs(np.asarray(ladrc4.theta) - np.asarray(delayed.theta))) > 0.1


def test_checkpointed_scan_gives_the_same_values_and_gradients():
    # A delay line in the carry (a 20 ms control delay), the LESO and the SMC: the state that the
    # segments must hand on intact. (At 50 ms this loop oscillates with growing amplitude, which
    # amplifies the two programs' round-off in the gradient to 1e-9.)
    config, params = legjax.configure("ladrc", T=2.0, control_delay=0.02)
    plain = legjax.rollout(config, params)
    segmented = legjax.rollout(config, params, checkpoint=37)  # 2001 samples: the last segment is padded
    # Two compiled programs: XLA may contract a·b + c into one fused multiply-add in one and not in
    # the other, so the values agree to round-off, not to the bit.
    for field in legjax.Trajectory._fields:
        np.testing.assert_allclose(np.asarray(getattr(plain, field)), np.asarray(getattr(segmented, field)), rtol=1e-12, atol=1e-12, err_msg=field)

    def loss(gains, checkpoint):
        return legjax.rollout_metrics(config, params._replace(gains=gains), checkpoint=checkpoint)["ise_theta1"]

    gradient = jax.jit(jax.grad(loss), static_argnums=1)
    g_plain = gradient(params.gains, None)
    g_seg = gradient(params.gains, 37)
    for a, b in zip(jax.tree_util.tree_leaves(g_plain), jax.tree_util.tree_leaves(g_seg)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-14)


def test_feedforward_gain_spans_setpoint_and_feedforward_modes():
    """k_ff = 0 is the paper's set-point mode (Table 2 unchanged), k_ff = 1 the `feedforward`
    reference mode, and values between move the loop continuously (∂/∂k_ff exact and nonzero)."""
    config, params = legjax.configure("sp", T=3.0)
    ff_config, _ = legjax.configure("sp", T=3.0, smc_reference="feedforward")
    key = jax.random.PRNGKey(4)

    def theta1(k_ff, cfg=config):
        return legjax.rollout(cfg, params._replace(gains=params.gains._replace(k_ff=jnp.asarray(k_ff))), key).theta[:, 0]

    assert float(params.gains.k_ff) == 0.0
    np.testing.assert_array_equal(np.asarray(theta1(1.0)), np.asarray(theta1(0.0, ff_config)))  # k_ff ignored there
    assert np.max(np.abs(np.asarray(theta1(0.5)) - np.asarray(theta1(0.0)))) > 1e-3

    def ise(k_ff):
        return legjax.rollout_metrics(config, params._replace(gains=params.gains._replace(k_ff=k_ff)), key)["ise_theta1"]

    g = float(jax.jit(jax.grad(ise))(jnp.asarray(0.5)))
    h = 1e-5
    fd = (float(ise(jnp.asarray(0.5 + h))) - float(ise(jnp.asarray(0.5 - h)))) / (2 * h)
    assert g != 0.0 and abs(g - fd) <= 1e-5 * abs(fd)


def test_table2_and_tuned_leaves_are_one_program():
    """Default leaves are strongly typed like the tuner's decoded gains (jnp.asarray(2.0) alone is
    weakly typed, and jit compiles once per weak-type pattern): the first tuned evaluation
    reuses Table 2's program."""
    from legjax.metrics import _rollout_metrics
    from legjax.tuning import make_space

    config, params = legjax.configure("smc", T=0.25)
    assert not any(leaf.weak_type for leaf in jax.tree_util.tree_leaves(params))
    legjax.rollout_metrics(config, params)
    size = _rollout_metrics._cache_size()
    space = make_space("smc")
    tuned = space.decode(space.encode(params.gains) + 0.1, params.gains)
    legjax.rollout_metrics(config, params._replace(gains=tuned))
    legjax.rollout_metrics(config, params._replace(gains=params.gains._replace(Kf=90.0)))  # a Python float too
    assert _rollout_metrics._cache_size() == size
