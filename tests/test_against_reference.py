"""The jitted rollout against the independent NumPy loop of reference_impl.py, to round-off."""

import jax
import numpy as np
import pytest
import reference_impl as ref

import legjax

T = 3.0
# rhmpc's independent loop (NumPy + OSQP) is tests/test_rhmpc.py: its QPs agree to the solver's tolerance, not round-off.
CASES = [(scheme, dist, {}) for scheme in legjax.SCHEMES if scheme != "rhmpc" for dist in ("none", "step", "uniform")]
CASES += [
    ("sp", "uniform", {"predictor": "model"}),
    ("sp", "step", {"predictor": "model", "saturation": False}),
    ("ladrc", "uniform", {"leso": "euler"}),
    ("smc", "uniform", {"saturation": 30.0}),
    ("ladrc4", "uniform", {"delay": 1.2345}),  # a fractional delay: 1234.5 steps
    ("ladrc", "uniform", {"control_delay": 0.0505, "saturation": 120.0}),
    # Partial feedforward of the reference's derivatives in the SMC (the k_ff leaf).
    ("sp", "uniform", {"predictor": "model", "gains": {**legjax.gains_to_dict(legjax.table2_gains("sp")), "k_ff": 0.6}}),
    # The sampled force sensors of every published tuned sp (Config.force_sensor), below their
    # stability bounds on K_f (1 for the one-step delay, 10.03 at 200 rad/s: tests/test_force_sensor.py).
    ("smc", "uniform", {"force_sensor": "delay", "gains": {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 0.5}}),
    ("smc", "step", {"force_sensor": "lowpass", "saturation": 60.0, "gains": {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 5.0}}),
    ("mpc", "uniform", {"force_sensor": "lowpass", "force_bandwidth": 50.0}),
    # The force feedback compared with f_d through the sensor's model (Config.force_reference).
    ("smc", "uniform", {"force_sensor": "lowpass", "force_reference": "matched", "force_bandwidth": 50.0,
                        "gains": {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 2.0}}),
    # The integral force law of every shipped tuned sp (Config.force_law), with and without the matched reference.
    ("smc", "uniform", {"force_sensor": "lowpass", "force_law": "integral",
                        "gains": {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 5.0, "Ki": 300.0}}),
    ("smc", "step", {"force_sensor": "lowpass", "force_law": "integral", "force_reference": "matched",
                     "gains": {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 5.0, "Ki": 300.0}}),
    ("sp", "uniform", {"predictor": "model", "force_sensor": "lowpass", "gains": {**legjax.gains_to_dict(legjax.table2_gains("sp")), "Kf": 5.0}}),
    # The force decoupled from the motion (Config.force_decoupling), in the SMC and the model predictor's.
    ("sp", "uniform", {"predictor": "model", "force_decoupling": True}),
    ("sp", "uniform", {"predictor": "model", "force_sensor": "lowpass", "force_decoupling": True,
                       "gains": {**legjax.gains_to_dict(legjax.table2_gains("sp")), "Kf": 5.0}}),
]


def _case_id(value) -> str:
    if not isinstance(value, dict):
        return str(value)
    table2 = legjax.gains_to_dict(legjax.table2_gains("sp")) | legjax.gains_to_dict(legjax.table2_gains("smc"))
    def text(key, x):
        return ",".join(f"{n}={v}" for n, v in x.items() if table2.get(n) != v) if key == "gains" else f"{key}={x}"
    return ",".join(text(k, x) for k, x in value.items())


def _rollout(scheme, seed, **options):
    """`legjax.run`'s trajectory (the same configuration, key and compiled rollout) without the
    metrics these tests do not read (computed op by op, a few tenths of a second a case)."""
    config, params = legjax.configure(scheme, **options)
    return legjax.rollout(config, params, jax.random.PRNGKey(seed)), config, params


def _gains(params):
    return {k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in legjax.gains_to_dict(params.gains).items()}


@pytest.mark.parametrize("scheme,disturbance,options", CASES, ids=_case_id)
def test_rollout_matches_numpy_reference(scheme, disturbance, options):
    traj, config, params = _rollout(scheme, 7, disturbance=disturbance, T=T, **options)
    expected = ref.simulate(
        scheme, np.asarray(traj.d), dt=config.dt, gains=_gains(params), saturate=config.saturation,
        limit=float(params.torque_limit), delay=float(params.sensor_delay), sensor=config.sensor,
        predictor=config.predictor, leso=config.leso, order=config.order, control_delay=float(params.control_delay),
        force_sensor=config.force_sensor, force_bandwidth=float(params.force_bandwidth), force_reference=config.force_reference,
        force_law=config.force_law, s_min=config.s_min, force_decoupling=config.force_decoupling,
    )  # fmt: skip
    assert not bool(traj.diverged)
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), expected["theta1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.dtheta[:, 0]), expected["dtheta1"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(traj.measurement), expected["measurement"], rtol=0, atol=1e-9)
    regular = np.asarray(traj.regular)
    np.testing.assert_allclose(np.asarray(traj.f)[regular], expected["f"][regular], rtol=1e-8, atol=1e-7)
    np.testing.assert_allclose(np.asarray(traj.tau_applied), expected["tau_applied"], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.tau)[regular], expected["tau"][regular], rtol=1e-9, atol=1e-6)
    # The derived quantities of the trajectory follow the constraint and the references exactly.
    np.testing.assert_allclose(np.asarray(traj.theta[:, 1]), np.pi - 2 * np.asarray(traj.theta[:, 0]), atol=1e-15)
    t = np.asarray(traj.t)
    np.testing.assert_allclose(np.asarray(traj.theta_ref[:, 0]), 0.5 + 0.8 * np.sin(t), atol=1e-15)
    np.testing.assert_allclose(np.asarray(traj.f_ref), 50 * np.cos(t), atol=1e-12)


def test_model_mismatch_matches_reference():
    """A true plant other than the nominal one (controllers keep the nominal p)."""
    p_true = ref.P * np.array([1.2, 0.9, 1.1, 0.85, 1.15])
    config, params = legjax.configure("smc", disturbance="step", T=T)
    params = params._replace(plant=params.plant._replace(p=np.asarray(p_true)))
    traj = legjax.rollout(config, params)
    expected = ref.simulate("smc", np.asarray(traj.d), gains=_gains(params), p_true=p_true)
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), expected["theta1"], atol=1e-9)
    regular = np.asarray(traj.regular)
    np.testing.assert_allclose(np.asarray(traj.f)[regular], expected["f"][regular], rtol=1e-8, atol=1e-7)
    nominal = legjax.rollout(config, params._replace(plant=params.nominal))
    assert np.max(np.abs(np.asarray(nominal.theta) - np.asarray(traj.theta))) > 1e-3  # the mismatch matters


def test_a_third_order_leso_with_the_sensor_off_matches_reference():
    """LADRC orders other than Table 2's 2 and 4 (here N = 3, ẑ(0) = 0), with the sensor switched off
    (the LESO and the Smith predictor see θ1 itself, delayed by D), and the model predictor: the
    whole loop against the NumPy reference, which builds the order-N LESO from np.poly."""
    traj, config, params = _rollout("sp", 7, disturbance="uniform", T=1.5, order=3, sensor=False, predictor="model", delay=0.6)
    assert config.order == 3 and not config.sensor and np.asarray(params.gains.z0).shape == (4,)
    expected = ref.simulate("sp", np.asarray(traj.d), gains=_gains(params), saturate=config.saturation, delay=0.6, sensor=False,
                            predictor="model", order=3)  # fmt: skip
    assert not bool(traj.diverged)
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), expected["theta1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.measurement), expected["measurement"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.tau_applied), expected["tau_applied"], rtol=1e-9, atol=1e-6)
    regular = np.asarray(traj.regular)
    np.testing.assert_allclose(np.asarray(traj.f)[regular], expected["f"][regular], rtol=1e-8, atol=1e-7)
