"""Config.force_samples 'regular': the integral force law feeds back a copy of the sampled force
sensor's reading in which the samples taken near sin θ1 = 0 are replaced by the force reference
through the sensor's model (`inner_loop.cleaned_reading`, docs/model.md, "Force samples outside
the regular set").

Checked three ways: against the NumPy reference implementation, which writes the copy in its own
form (c⁺ = a·c + v·(f_m⁺ − a·f_m) + (1 − v)(1 − a)·f_d) over a run that crosses the singularity;
bit for bit equal to 'all' on a run that never leaves the regular set (the copy is the reading);
and on the realistic scenario where feeding back every sample commanded 3·10⁵ N·m (mc seed 777,
sample 172, with the gains shipped before the option existed).
"""

import json

import jax
import numpy as np
import pytest
import reference_impl as ref

import legjax
from legjax.checks import InputError
from legjax.noise import realistic_noise

GAINS = {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 5.0, "Ki": 300.0}
# The one-step delay sensor (a = 0: c = v·m̃ + (1 − v)·f_d) below its bound K_f < 1 + K_i dt/2 (docs/model.md).
DELAY_GAINS = {**GAINS, "Kf": 0.5}


def _rollout(T, force_samples, force_sensor="lowpass", **options):
    gains = GAINS if force_sensor == "lowpass" else DELAY_GAINS
    config, params = legjax.configure("smc", disturbance="uniform", T=T, force_samples=force_samples, force_sensor=force_sensor,
                                      force_law="integral", gains=gains, **options)  # fmt: skip
    return legjax.rollout(config, params, jax.random.PRNGKey(7)), config, params


def _reference(traj, config, params, force_samples):
    gains = {k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in legjax.gains_to_dict(params.gains).items()}
    return ref.simulate("smc", np.asarray(traj.d), dt=config.dt, gains=gains, saturate=config.saturation,
                        limit=float(params.torque_limit), force_sensor=config.force_sensor, force_bandwidth=float(params.force_bandwidth),
                        force_law="integral", s_min=config.s_min, force_samples=force_samples)  # fmt: skip


@pytest.mark.parametrize("force_sensor", ["lowpass", "delay"])
def test_regular_samples_match_the_numpy_reference_across_the_singularity(force_sensor):
    # θ1d = 0.5 + 0.8 sin t passes θ1 = 0 at t ≈ 3.82 s: the copy replaces the samples taken there.
    traj, config, params = _rollout(4.5, "regular", force_sensor)
    expected, everything = _reference(traj, config, params, "regular"), _reference(traj, config, params, "all")
    assert not bool(traj.diverged)
    theta1 = np.asarray(traj.theta[:, 0])
    assert np.min(np.abs(np.sin(theta1))) < 0.25 * config.s_min  # the run crosses where every sample is replaced
    np.testing.assert_allclose(theta1, expected["theta1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.dtheta[:, 0]), expected["dtheta1"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(traj.tau_applied), expected["tau_applied"], rtol=1e-9, atol=1e-6)
    regular = np.asarray(traj.regular)
    np.testing.assert_allclose(np.asarray(traj.tau)[regular], expected["tau"][regular], rtol=1e-9, atol=1e-6)
    # Feeding back every sample is another run: the replaced samples change the commands.
    assert np.max(np.abs(everything["tau_applied"] - expected["tau_applied"])) > 1e-3  # 1000x the tolerance above


def test_regular_samples_are_all_samples_inside_the_regular_set():
    """Over 3 s the leg stays far from sin θ1 = 0: the copy is the reading (δ ≡ 0), with every
    sensor's noise on (the force noise enters the reading once). The two Configs compile to two
    programs: at the users' XLA settings they agree bit for bit, at the suite's (tests/conftest.py)
    to the last bits."""
    def noisy(force_samples):
        config, params = legjax.configure("smc", disturbance="uniform", T=3.0, force_samples=force_samples, force_sensor="lowpass",
                                          force_law="integral", gains=GAINS, sensor_errors=True)  # fmt: skip
        params = params._replace(noise=realistic_noise())
        return legjax.rollout(config, params, jax.random.PRNGKey(7)), config

    (regular, config), (every, _) = noisy("regular"), noisy("all")
    assert np.min(np.abs(np.sin(np.asarray(regular.theta[:, 0])))) > config.s_min
    for name in ("theta", "dtheta", "f", "tau", "tau_applied"):
        np.testing.assert_allclose(np.asarray(getattr(regular, name)), np.asarray(getattr(every, name)), rtol=1e-12, atol=1e-12,
                                   err_msg=name)  # fmt: skip


# The shipped sp gains of commit 464e97f (tuned feeding back every sample) and the key of mc seed
# 777's sample 172, where they commanded 3.08·10⁵ N·m: the leg passes θ1 = 0.014 rad at t ≈ 1.25 s,
# the rigid contact force there reaches 10⁵ N, and the lowpass reading still held it when the
# feedback's gate reopened.
SP_GAINS = {
    "omega_o": 10.59506262064841, "omega_c": 4.927399611110687, "b0": 8.915708306761347,
    "z0": [-0.028444836962490658, -0.5409754160015589, -0.0006071296582540198], "Kp": [42.95153669724135, 38.25091002886898],
    "Kf": 4.968599471414278, "Delta": 5.12698850362915, "k_ff": 0.08790531832778171, "k_pv": 0.12975706555755764,
    "Ki": 530.7260069201992, "Tf": 11.461104784061984, "k_rf": 0.08183715793217707,
}  # fmt: skip


def test_regular_samples_keep_the_commands_bounded_on_the_realistic_scenario_that_reached_3e5():
    from legjax.run import scenario_family, scenario_params

    fam = scenario_family("realistic")
    key = jax.random.fold_in(jax.random.PRNGKey(777), 172)

    def replay(force_samples):
        config, params = legjax.configure("sp", T=3.0, scenario=fam, gains=SP_GAINS, predictor="model", order=2, z0_mode="bumpless",
                                          force_law="integral", force_reference="matched", smith_filter=True, force_samples=force_samples)  # fmt: skip
        return legjax.rollout(config, scenario_params(params, fam, key)[0], key)

    regular, every = replay("regular"), replay("all")
    assert not bool(regular.diverged)
    assert np.max(np.abs(np.asarray(every.tau))) > 1e5  # every sample fed back: the study's 3.08e5 N·m
    assert np.max(np.abs(np.asarray(regular.f))) > 1e4  # the spike is in the world, the leg's own force,
    assert np.max(np.abs(np.asarray(regular.tau))) < 1e3  # and no longer in the commands


def test_a_gains_files_structure_and_the_tuners_defaults_carry_the_choice(tmp_path):
    from legjax.tuning.options import TuneOptions

    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"scheme": "smc", "gains": GAINS, "structure": {"force_law": "integral", "force_samples": "regular"}}))
    config, _ = legjax.configure("smc", force_sensor="lowpass", gains=str(path))
    assert (config.force_law, config.force_samples) == ("integral", "regular")
    config, _ = legjax.configure("smc", force_sensor="lowpass", gains=str(path), force_samples="all")  # told otherwise
    assert config.force_samples == "all"
    assert TuneOptions.recommended("sp").force_samples == "regular"
    # The paper's law takes every sample unless told otherwise (the recommended 'regular' is the integral law's).
    assert TuneOptions.recommended("sp", force_law="proportional").force_samples == "all"
    assert TuneOptions.recommended("sp", force_law="proportional", force_samples="regular").force_samples == "regular"


def test_regular_samples_need_the_integral_force_law():
    with pytest.raises(InputError, match="force_samples='regular' needs force_law='integral'"):
        legjax.configure("smc", force_sensor="lowpass", force_samples="regular")
    with pytest.raises(InputError, match="force_samples"):
        legjax.configure("smc", force_sensor="lowpass", force_law="integral", force_samples="some")
