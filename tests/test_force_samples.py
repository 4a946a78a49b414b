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

import jax
import numpy as np
import pytest
import reference_impl as ref
from gains_files import replayed_config, smc_gains_file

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

    structure = {"force_law": "integral", "force_samples": "regular"}
    config = replayed_config(tmp_path, GAINS, structure)
    assert (config.force_law, config.force_samples) == ("integral", "regular")
    assert replayed_config(tmp_path, GAINS, structure, force_samples="all").force_samples == "all"  # told otherwise
    assert TuneOptions.recommended("sp").force_samples == "regular"
    # The paper's law takes every sample unless told otherwise (the recommended 'regular' is the integral law's).
    assert TuneOptions.recommended("sp", force_law="proportional").force_samples == "all"
    assert TuneOptions.recommended("sp", force_law="proportional", force_samples="regular").force_samples == "regular"


def test_regular_samples_need_the_integral_force_law():
    with pytest.raises(InputError, match="force_samples='regular' needs force_law='integral'"):
        legjax.configure("smc", force_sensor="lowpass", force_samples="regular")
    with pytest.raises(InputError, match="force_samples"):
        legjax.configure("smc", force_sensor="lowpass", force_law="integral", force_samples="some")


# Config.command_scaling: the controller scales its command to the torque limit, keeping its
# direction, instead of leaving each joint to the motors' clip (docs/model.md, "Scaling the command
# to the torque limit").


def test_the_scaled_command_matches_the_numpy_reference_under_a_low_torque_limit():
    traj, config, params = _rollout(3.0, "all", saturation=30.0, command_scaling=True)
    expected = ref.simulate("smc", np.asarray(traj.d), dt=config.dt, gains=GAINS, saturate=True, limit=30.0, force_sensor="lowpass",
                            force_bandwidth=float(params.force_bandwidth), force_law="integral", s_min=config.s_min,
                            command_scaling=True)  # fmt: skip
    clipped = ref.simulate("smc", np.asarray(traj.d), dt=config.dt, gains=GAINS, saturate=True, limit=30.0, force_sensor="lowpass",
                           force_bandwidth=float(params.force_bandwidth), force_law="integral", s_min=config.s_min)  # fmt: skip
    assert not bool(traj.diverged)
    applied, commanded = np.asarray(traj.tau_applied), np.asarray(traj.tau)
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), expected["theta1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(applied, expected["tau_applied"], rtol=1e-9, atol=1e-6)
    # Saturated steps keep the command's direction (the clip of each joint alone would not) ...
    saturated = np.max(np.abs(commanded), axis=1) > 30.0
    assert saturated.sum() > 10
    np.testing.assert_allclose(applied[saturated] * np.max(np.abs(commanded[saturated]), axis=1, keepdims=True),
                               30.0 * commanded[saturated], rtol=1e-12, atol=1e-9)  # fmt: skip
    # ... and the run is not the clipped one.
    assert np.max(np.abs(clipped["tau_applied"] - expected["tau_applied"])) > 1.0


def test_the_scaled_command_stops_the_chatter_of_the_lightest_corner_plant():
    """The sp gains of commit 404a256 on the corner plant p = (0.8, 0.8, 1.2, 1.2, 1.2)·p0, true delay
    0.8·D' (MODEL.md §9's corner set, the lightest reduced inertia): with the motors' clip alone the
    loop chatters at the sample rate from the start (2.7e3 N·m commanded over 2.5 s); scaled, the
    largest command is the first step's."""
    from legjax import scenarios

    gains = {
        "omega_o": 9.633249274235515, "omega_c": 5.105021316439823, "b0": 10.251723803162633,
        "z0": [-0.08144636668609224, -0.40144419209370197, 0.08570984365351599], "Kp": [69.86915944608766, 49.944832495995286],
        "Kf": 6.341048517375723, "Delta": 3.5591713639754397, "k_ff": 0.3810489948232829, "k_pv": 0.21440864494607886,
        "Ki": 3190.3319860048655, "Tf": 10.296110711882443, "k_rf": 0.34153290759338145,
    }  # fmt: skip
    knobs = jax.tree_util.tree_map(lambda v: v[14], scenarios.corner_knobs())
    assert np.asarray(knobs.plant_factors).tolist() == [0.8, 0.8, 1.2, 1.2, 1.2] and float(knobs.delay_factor) == 0.8

    def peak(command_scaling):
        config, params = legjax.configure("sp", T=2.5, scenario="paper", gains=gains, predictor="model", order=2, z0_mode="bumpless",
                                          force_law="integral", force_reference="matched", force_samples="regular", smith_filter=True,
                                          force_sensor="lowpass", max_delay=2.4, command_scaling=command_scaling)  # fmt: skip
        traj = legjax.rollout(config, scenarios.apply(params, knobs, None), jax.random.PRNGKey(0))
        return float(np.max(np.abs(np.asarray(traj.tau))))

    clipped, scaled = peak(False), peak(True)
    assert clipped > 2e3  # the chatter
    assert scaled < 400.0  # the start-up's first commands (325 N·m at 1 ms), nothing after


def test_the_command_scaling_reaches_every_command_from_a_gains_file_and_its_flag(tmp_path):
    from legjax import mc_args, tune_args

    path = smc_gains_file(tmp_path, GAINS, {"force_law": "integral", "force_samples": "regular", "command_scaling": True})
    config, _ = legjax.configure("smc", force_sensor="lowpass", gains=str(path))
    assert config.command_scaling is True
    # mc records the file's structure as its flags' "on"/"off" and builds the study's Config from them.
    args = mc_args.parser().parse_args(["--scheme", "smc", "--gains", str(path), "--force-sensor", "lowpass", "--n", "2"])
    study = mc_args.study_of(args)
    assert args.command_scaling == "on" and study.config.command_scaling is True
    args = mc_args.parser().parse_args(["--scheme", "smc", "--gains", str(path), "--force-sensor", "lowpass", "--n", "2",
                                        "--command-scaling", "off"])  # fmt: skip
    assert mc_args.study_of(args).config.command_scaling is False
    options = tune_args.options_from_args(tune_args.parser().parse_args(["--scheme", "sp"]))
    assert options.command_scaling is True and options.setup(1.0)[0].command_scaling is True
    options = tune_args.options_from_args(tune_args.parser().parse_args(["--scheme", "sp", "--command-scaling", "off"]))
    assert options.command_scaling is False
