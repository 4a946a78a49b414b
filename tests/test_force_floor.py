"""The force floor (`legjax.studies.force_floor`): the regular-set ISE f that no causal controller
with a sampled force sensor avoids under the uniform disturbance.

Checked against the independent KKT leg of reference_impl (∂f/∂d from the constrained system, not
from Eq. (5)'s force row), and against rollouts: the ISE f a controller has on the hold starts is
at least the floor along its own trajectory, in the mean over disturbance draws.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_impl as ref

import legjax
from legjax.studies.force_floor import force_floor, hold_starts


def _numpy_floor(T, amplitude, p=ref.P, hold=0.1, dt=1e-3, s_min=0.05):
    """Σ over the first sample of each hold interval, on the regular set along θ1d = 0.5 + 0.8 sin t,
    of Var(f's response to d) = Σ_j (∂f/∂d_j)² a_j² / 3, with ∂f/∂d from the KKT system."""
    total = 0.0
    for k in range(round(T / dt) + 1):
        t = k * dt
        if k > 0 and math.floor((t + 0.5 * dt) / hold) == math.floor((t - 0.5 * dt) / hold):
            continue
        th = 0.5 + 0.8 * math.sin(t)
        if abs(math.sin(th)) < s_min:
            continue
        x = np.array([th, 0.8 * math.cos(t)])
        f0 = ref.accel_and_force(x, np.zeros(2), p)[1]
        grad = [ref.accel_and_force(x, np.eye(2)[j], p)[1] - f0 for j in range(2)]
        total += sum(g * g * a * a for g, a in zip(grad, amplitude)) / 3.0 * dt
    return total


@pytest.mark.parametrize("amplitude, factors", [((1.0, 1.0), (1.0,) * 5), ((2.0, 5.0), (1.2, 0.8, 1.1, 0.9, 1.0))])
def test_the_floor_is_the_variance_of_the_force_jump_from_the_kkt_leg(amplitude, factors):
    config, params = legjax.configure("smc", T=4.0, force_sensor="lowpass")
    p = np.asarray(params.plant.p) * np.asarray(factors)
    params = params._replace(plant=params.plant._replace(p=jnp.asarray(p)),
                             disturbance=params.disturbance._replace(amplitude=jnp.asarray(amplitude)))  # fmt: skip
    got = float(jax.jit(force_floor, static_argnums=0)(config, params))
    assert got == pytest.approx(_numpy_floor(4.0, amplitude, p), rel=1e-10)
    # 41 hold starts in [0, 4] s; the reference leaves the regular set near t = 3.82 s.
    assert int(hold_starts(config, params).sum()) == 41
    assert got > 0.0


def test_the_floor_needs_a_sampled_force_sensor_and_a_uniform_disturbance():
    config, params = legjax.configure("smc", T=1.0)
    with pytest.raises(ValueError, match="not force_sensor='ideal'"):
        force_floor(config, params)
    config, params = legjax.configure("smc", T=1.0, force_sensor="delay", disturbance="step")
    assert float(force_floor(config, params)) == 0.0


def test_no_controller_goes_below_the_floor_in_the_mean():
    """Over 48 draws of a ±6 N·m uniform disturbance, the ISE f of the first sample of each hold
    interval (regular set) has a mean at least the floor along each run's own trajectory, with the
    force feedback near the one-sample loop's limit (K_f = 0.9 < 1) and without it (measured:
    0.54 and 0.45 N²·s against a floor of 0.38)."""
    config, params = legjax.configure("smc", T=3.0, force_sensor="delay", saturation=False)
    params = params._replace(disturbance=params.disturbance._replace(amplitude=jnp.asarray([6.0, 6.0])))
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(48))
    starts = hold_starts(config, params)

    @jax.jit
    def jump_ise_and_floor(params, key):
        traj = legjax.rollout(config, params, key)
        e = jnp.where(starts & traj.regular, traj.f - traj.f_ref, 0.0)
        return jnp.sum(e * e) * config.dt, force_floor(config, params, traj.theta[:, 0])

    for kf in (0.9, 0.0):
        gains = params.gains._replace(Kf=jnp.asarray(kf))
        ise, floor = jax.vmap(jump_ise_and_floor, in_axes=(None, 0))(params._replace(gains=gains), keys)
        ise, floor = np.asarray(ise), np.asarray(floor)
        # The sampling error of the mean of 48 draws is about 0.2 of the mean here: a 0.75 margin.
        print(kf, ise.mean(), floor.mean(), ise.std() / np.sqrt(48))
        assert ise.mean() >= 0.75 * floor.mean(), (kf, ise.mean(), floor.mean())
        assert floor.mean() > 0.0


def test_the_evaluation_table_carries_the_floor_of_each_held_out_scenario():
    from legjax import scenarios
    from legjax.tuning.evaluation import FLOOR_LABEL, force_floor_row, format_rows
    from legjax.tuning.objective import ScenarioBatch

    fam = scenarios.family("realistic")
    config, params = legjax.configure("sp", T=2.0, scenario=fam)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(5))
    knobs = scenarios.draw_batch(fam, keys)
    row = force_floor_row(config, params, ScenarioBatch(keys, knobs), fam)
    each = [float(force_floor(config, scenarios.apply(params, jax.tree_util.tree_map(lambda v: v[i], knobs), fam))) for i in range(5)]
    assert row["controller"] == FLOOR_LABEL and row["n"] == 5
    assert row["ise_f"]["max"] == pytest.approx(max(each), rel=1e-12)
    assert row["ise_f"]["p50"] == pytest.approx(float(np.median(each)), rel=1e-12)
    assert math.isnan(row["ise_theta1"]["p50"])
    line = format_rows([row]).splitlines()[-1]
    assert "—" in line and f"{row['ise_f']['p50']:.3g}" in line
    # Under ideal force sensing the floor does not hold: no row.
    ideal, ideal_params = legjax.configure("sp", T=2.0, scenario=fam, force_sensor="ideal")
    assert force_floor_row(ideal, ideal_params, ScenarioBatch(keys, knobs), fam) is None
