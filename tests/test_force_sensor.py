"""The sampled force sensors (Config.force_sensor): the stability bound of the force recurrence, the
limits in which the sensors coincide, and the tuner's bound on K_f."""

import math

import jax
import numpy as np
import pytest

import legjax
from legjax.tuning import TuneOptions, Tuner


def _smc(force_sensor: str, Kf: float, T: float = 2.0, **kwargs):
    gains = legjax.gains_to_dict(legjax.table2_gains("smc")) | {"Kf": Kf}
    return legjax.run("smc", disturbance="none", T=T, gains=gains, force_sensor=force_sensor, **kwargs)


@pytest.mark.parametrize("force_sensor, bandwidth", [("delay", None), ("lowpass", 200.0)])
def test_the_sampled_force_loop_is_stable_below_its_bound_and_grows_at_its_rate_above(force_sensor, bandwidth):
    """m⁺ = a·m + (1 − a)·f with f = c − K_f·m (the SMC's force feedback, ∂f/∂m = −K_f) is stable iff
    |a − (1 − a)·K_f| < 1, i.e. K_f < (1 + a)/(1 − a): 1 for the one-step delay, 10.03 at 200 rad/s.
    Checked 1 % either side of the bound."""
    a = 0.0 if bandwidth is None else math.exp(-bandwidth * 1e-3)
    bound = (1.0 + a) / (1.0 - a)
    extra = {} if bandwidth is None else {"force_bandwidth": bandwidth}
    below = _smc(force_sensor, 0.99 * bound, **extra)
    above = _smc(force_sensor, 1.01 * bound, **extra)
    ideal = _smc("ideal", 0.99 * bound)
    assert not below.metrics["diverged"]
    # Below the bound the sampled loop settles to the ideal loop's force; above it the error grows
    # by |a − (1 − a)·K_f| > 1 per step until the state leaves the admissible set.
    late = slice(1000, None)
    e_below = np.abs(np.asarray(below.trajectory.f)[late] - np.asarray(ideal.trajectory.f)[late])
    assert e_below.max() < 1.0  # N, against a 50 N reference
    assert above.metrics["diverged"] or np.abs(np.asarray(above.trajectory.f)[late]).max() > 1e6
    # 1 % above the bound the error grows by exactly that factor per step (its fitted rate, while it
    # is between 10 mN and 100 N, against log|a − (1 − a)·K_f|: 0.00995 and 0.0180 per step).
    ideal_above = _smc("ideal", 1.01 * bound)
    e = np.abs(np.asarray(above.trajectory.f) - np.asarray(ideal_above.trajectory.f))
    k = np.flatnonzero((e > 1e-2) & (e < 1e2))
    assert k.size > 100
    rate = np.polyfit(k, np.log(e[k]), 1)[0]
    assert rate == pytest.approx(math.log(abs(a - (1.0 - a) * 1.01 * bound)), rel=1e-3)


def test_a_lowpass_of_unbounded_bandwidth_is_the_one_step_delay():
    """a = exp(−ω_f·dt) → 0: the filter passes the last sample, exactly the 'delay' sensor."""
    fast = _smc("lowpass", 0.5, force_bandwidth=1e6)
    delay = _smc("delay", 0.5)
    np.testing.assert_allclose(np.asarray(fast.trajectory.f), np.asarray(delay.trajectory.f), rtol=0, atol=1e-12)


def test_without_force_feedback_the_force_sensor_changes_nothing():
    """With K_f → 0 the command does not depend on the measured force, so every sensor gives the
    ideal loop's trajectory (the sensor acts only through the feedback)."""
    ideal = _smc("ideal", 1e-12)
    for sensor in ("delay", "lowpass"):
        other = _smc(sensor, 1e-12)
        np.testing.assert_allclose(np.asarray(other.trajectory.theta), np.asarray(ideal.trajectory.theta), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(other.trajectory.f), np.asarray(ideal.trajectory.f), rtol=0, atol=1e-8)


def test_force_sensor_options_are_checked():
    with pytest.raises(ValueError, match="force_sensor='camera' is not one of"):
        legjax.Config("smc", force_sensor="camera")
    with pytest.raises(ValueError, match="force_bandwidth=100.0 applies only to force_sensor='lowpass'"):
        legjax.configure("smc", force_bandwidth=100.0)
    with pytest.raises(ValueError, match="force_bandwidth=-1.0 must be a positive"):
        legjax.configure("smc", force_sensor="lowpass", force_bandwidth=-1.0)
    config, params = legjax.configure("smc", force_sensor="lowpass")
    with pytest.raises(ValueError, match="force_bandwidth=0.0 must be > 0"):
        legjax.validate(config, params._replace(force_bandwidth=jax.numpy.asarray(0.0)))


def test_the_tuner_bounds_Kf_below_the_sampled_loops_limit():
    tuner = Tuner(TuneOptions("smc", force_sensor="lowpass", T=1.0, short_T=1.0, short_steps=0, steps=1, batch=1))
    a = math.exp(-0.2)
    limit = 0.9 * (1 + a) / (1 - a)
    kf = next(t for t in tuner.space.tunables if t.label == "Kf")
    assert kf.upper == pytest.approx(limit, rel=1e-12)
    assert float(tuner.params.gains.Kf) == pytest.approx(limit, rel=1e-12)  # Table 2's 140 moved onto the bound
    assert any("moves to 9.03" in note for note in tuner.notes)
    # A bound the user gives is kept as given.
    mine = Tuner(TuneOptions("smc", force_sensor="lowpass", bounds=(("Kf", 0.1, 200.0),), T=1.0, short_T=1.0, short_steps=0, steps=1, batch=1))
    assert next(t for t in mine.space.tunables if t.label == "Kf").upper == 200.0 and float(mine.params.gains.Kf) == 140.0


@pytest.mark.parametrize("force_sensor", ["delay", "lowpass"])
def test_the_gradient_through_a_sampled_force_sensor_is_the_central_differences(force_sensor):
    """d/ds of ∫ e_θ1² + 1e-4·e_f² dt along a direction in (K_f, K_p, Δ, ω_f): forward mode through
    the sensor's recurrence against central differences of the rollout itself."""
    config, params = legjax.configure("smc", T=1.0, force_sensor=force_sensor, disturbance="uniform",
                                      gains=legjax.gains_to_dict(legjax.table2_gains("smc")) | {"Kf": 0.5 if force_sensor == "delay" else 5.0})  # fmt: skip
    key = jax.random.PRNGKey(3)

    def shifted(s):
        gains = params.gains._replace(Kf=params.gains.Kf * (1 + 0.1 * s), Kp=params.gains.Kp * (1 - 0.05 * s), Delta=params.gains.Delta * (1 + 0.2 * s))
        return params._replace(gains=gains, force_bandwidth=params.force_bandwidth * (1 + 0.3 * s))

    @jax.jit
    def cost(s):
        traj = legjax.rollout(config, shifted(s), key)
        e_theta1 = traj.theta_ref[:, 0] - traj.theta[:, 0]
        return jax.numpy.sum(e_theta1**2 + 1e-4 * (traj.f_ref - traj.f) ** 2) * config.dt

    zero = jax.numpy.asarray(0.0)
    _, slope = jax.jvp(cost, (zero,), (jax.numpy.asarray(1.0),))
    h = 1e-4
    fd = (float(cost(zero + h)) - float(cost(zero - h))) / (2 * h)
    assert abs(fd) > 1e-6  # the direction moves the cost
    np.testing.assert_allclose(float(slope), fd, rtol=1e-6)


def test_the_figures_table2_baseline_is_stable_under_a_sampled_sensor():
    """before_after.png's "before" outside the scenario families: Table 2 as it is under ideal
    sensing; under a sampled sensor, where its K_f = 140 is unstable by construction, the K_f the
    search starts from (90 % of the limit), named in the label."""
    from legjax.force_loop import sampled_kf_limit
    from legjax.tune_finish import figure_baseline
    from legjax.tuning.options import TuneOptions

    _, params, label = figure_baseline(TuneOptions("smc"))
    assert float(params.gains.Kf) == 140.0 and label == "Table 2"
    config, params, label = figure_baseline(TuneOptions("smc", force_sensor="lowpass", saturation=200.0))
    limit = sampled_kf_limit(config, params)
    assert limit == pytest.approx(10.033, abs=1e-3) and float(params.gains.Kf) == pytest.approx(0.9 * limit)
    assert label == "Table 2, K_f = 9.03" and config.force_sensor == "lowpass" and config.saturation
