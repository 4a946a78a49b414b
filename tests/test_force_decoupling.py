"""Config.force_decoupling: the SMC's force command gives up the force that its own motion terms
cause in the controller's model, f† −= w·n·(K_p L + C L) r1/(J Jᵀ)
(`legjax.controllers.smc.motion_force`, docs/model.md, "Decoupling the force from the motion").

Checked against the NumPy reference implementation, which computes the released force as the
KKT solution of the leg for τ = τ0 alone (no n-row formula); by the model's identity that on the
nominal leg, without a disturbance and with ideal force sensing, the decoupled force is f_d exactly
on the regular set; by its gradient against central differences; and by its wiring.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_impl as ref
from gains_files import smc_gains_file

import legjax
from legjax.checks import InputError

GAINS = {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 5.0, "Ki": 300.0}


def _gains_lists(params):
    return {k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in legjax.gains_to_dict(params.gains).items()}


def test_the_decoupled_integral_law_matches_the_numpy_reference_across_the_singularity():
    # θ1d = 0.5 + 0.8 sin t passes θ1 = 0 at t ≈ 3.82 s, where the weight w shuts the release.
    config, params = legjax.configure("smc", disturbance="uniform", T=4.5, force_sensor="lowpass", force_law="integral", gains=GAINS,
                                      force_decoupling=True)  # fmt: skip
    traj = legjax.rollout(config, params, jax.random.PRNGKey(7))
    kwargs = dict(dt=config.dt, gains=_gains_lists(params), saturate=config.saturation, limit=float(params.torque_limit),
                  force_sensor="lowpass", force_bandwidth=float(params.force_bandwidth), force_law="integral", s_min=config.s_min)  # fmt: skip
    expected = ref.simulate("smc", np.asarray(traj.d), force_decoupling=True, **kwargs)
    coupled = ref.simulate("smc", np.asarray(traj.d), **kwargs)
    assert not bool(traj.diverged)
    assert np.min(np.abs(np.sin(np.asarray(traj.theta[:, 0])))) < 0.5 * config.s_min  # w = 0 there
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), expected["theta1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.tau_applied), expected["tau_applied"], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.f), expected["f"], rtol=1e-9, atol=1e-6)
    # The release changes the force by far more than the tolerance, and not the leg's motion
    # (Lᵀ Jᵀ = 0 on the nominal leg: the force term moves nothing).
    assert np.max(np.abs(coupled["f"] - expected["f"])) > 1.0
    np.testing.assert_allclose(coupled["theta1"], expected["theta1"], rtol=0, atol=1e-9)


def test_the_decoupled_paper_law_matches_the_numpy_reference_under_ideal_sensing():
    """Eq. (19)'s proportional law, Table 2's K_f = 140, with the algebraic loop solved exactly."""
    config, params = legjax.configure("smc", disturbance="uniform", T=2.0, force_decoupling=True)
    traj = legjax.rollout(config, params, jax.random.PRNGKey(3))
    expected = ref.simulate("smc", np.asarray(traj.d), dt=config.dt, gains=_gains_lists(params), saturate=config.saturation,
                            s_min=config.s_min, force_decoupling=True)  # fmt: skip
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), expected["theta1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.f), expected["f"], rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("force_law", ["proportional", "integral"])
def test_on_the_nominal_leg_the_decoupled_force_is_the_reference(force_law):
    """No disturbance, the ideal sensor, the controller's model the leg: the force the command
    causes is f_d + (1 − w)·f_0/(1 + w·K_f) (MODEL.md §2's loop; 1 + K_f for Eq. 19), so f = f_d wherever
    w = 1, from the first step on, though the start-up's position error is large (r1 ≈ −0.3 rad/s
    at t = 0 with Table 2's Δ, K_p L r1 of 3 N·m). Coupled, the same run's force error at t = 0 is
    K_p L r1 through n over 1 + K_f."""

    def forces(decoupling):
        config, params = legjax.configure("smc", disturbance="none", T=1.0, force_law=force_law, force_decoupling=decoupling,
                                          gains=GAINS if force_law == "integral" else None)  # fmt: skip
        traj = legjax.rollout(config, params)
        theta1 = np.asarray(traj.theta[:, 0])
        w_is_one = np.abs(np.sin(theta1)) >= 1.5 * config.s_min
        return np.asarray(traj.f) - np.asarray(traj.f_ref), w_is_one

    error, w_is_one = forces(True)
    assert w_is_one.all()  # the first second stays on the regular set
    np.testing.assert_allclose(error, 0.0, rtol=0, atol=1e-9)
    coupled, _ = forces(False)
    assert abs(coupled[0]) > 1e-3  # 1e6× the tolerance above


def test_the_gradient_through_the_decoupled_law_is_the_central_differences():
    """d/ds of ∫ e_θ1² + e_f² dt along (K_p, Δ, K_f): forward and reverse mode through the release
    (K_p and Δ enter it) against central differences of the rollout."""
    config, params = legjax.configure("smc", T=1.0, force_sensor="lowpass", force_law="integral", gains=GAINS, force_decoupling=True)
    key = jax.random.PRNGKey(3)

    def shifted(s):
        g = params.gains
        return params._replace(gains=g._replace(Kp=g.Kp * (1 + 0.2 * s), Delta=g.Delta * (1 - 0.1 * s), Kf=g.Kf * (1 + 0.1 * s)))

    @jax.jit
    def cost(s):
        traj = legjax.rollout(config, shifted(s), key)
        return jnp.sum((traj.theta_ref[:, 0] - traj.theta[:, 0]) ** 2 + (traj.f_ref - traj.f) ** 2) * config.dt

    zero = jnp.asarray(0.0)
    _, slope = jax.jvp(cost, (zero,), (jnp.asarray(1.0),))
    h = 1e-4
    fd = (float(cost(zero + h)) - float(cost(zero - h))) / (2 * h)
    assert abs(fd) > 1e-6
    np.testing.assert_allclose(float(slope), fd, rtol=1e-6)
    np.testing.assert_allclose(float(jax.grad(cost)(zero)), fd, rtol=1e-6)  # reverse mode, the tuner's for sp


def test_the_decoupling_reaches_every_command_from_a_gains_file_and_its_flag(tmp_path):
    from legjax import mc_args, tune_args

    path = smc_gains_file(tmp_path, GAINS, {"force_law": "integral", "force_decoupling": True})
    config, _ = legjax.configure("smc", force_sensor="lowpass", gains=str(path))
    assert config.force_decoupling is True
    args = mc_args.parser().parse_args(["--scheme", "smc", "--gains", str(path), "--force-sensor", "lowpass", "--n", "2"])
    assert mc_args.study_of(args).config.force_decoupling is True and args.force_decoupling == "on"
    args = mc_args.parser().parse_args(["--scheme", "smc", "--gains", str(path), "--force-sensor", "lowpass", "--n", "2",
                                        "--force-decoupling", "off"])  # fmt: skip
    assert mc_args.study_of(args).config.force_decoupling is False
    options = tune_args.options_from_args(tune_args.parser().parse_args(["--scheme", "sp"]))
    assert options.force_decoupling is True and options.setup(1.0)[0].force_decoupling is True
    assert options.inner_options().setup(1.0)[0].force_decoupling is True  # the cascade's SMC stage too
    options = tune_args.options_from_args(tune_args.parser().parse_args(["--scheme", "sp", "--force-decoupling", "off"]))
    assert options.force_decoupling is False
    assert tune_args.options_from_args(tune_args.parser().parse_args(["--scheme", "smc"])).force_decoupling is False


def test_the_decoupling_needs_an_smc():
    for scheme in ("mpc", "rhmpc"):
        with pytest.raises(InputError, match=f"force_decoupling=True applies only to the schemes with an SMC, not '{scheme}'"):
            legjax.Config(scheme=scheme, force_decoupling=True)
    with pytest.raises(InputError, match="force_decoupling=1 must be True or False"):
        legjax.Config(scheme="smc", force_decoupling=1)


def test_the_gradient_through_the_gate_of_the_release_is_the_central_differences():
    """Across the singularity (θ1 = 0 near t = 3.82 s), where the release's weight w closes and
    n/(J Jᵀ) grows as 1/sin θ1: reverse mode through the gate and the guarded division is finite
    and matches central differences of ∫ w_f(θ1)·e_f² + e_θ1² dt along K_p, w_f the smooth
    regular-set weight (the force is 10⁴ N where w_f = 0)."""
    from legjax.regular_set import smoothstep_regular

    config, params = legjax.configure("smc", T=4.5, force_sensor="lowpass", force_law="integral", gains=GAINS, force_decoupling=True)
    key = jax.random.PRNGKey(7)

    @jax.jit
    def cost(s):
        g = params.gains
        traj = legjax.rollout(config, params._replace(gains=g._replace(Kp=g.Kp * (1 + 0.2 * s))), key)
        weight = smoothstep_regular(jnp.abs(jnp.sin(traj.theta[:, 0])), config.s_min)
        return jnp.sum(weight * (traj.f_ref - traj.f) ** 2 + (traj.theta_ref[:, 0] - traj.theta[:, 0]) ** 2) * config.dt

    zero = jnp.asarray(0.0)
    traj = legjax.rollout(config, params, key)
    assert np.min(np.abs(np.sin(np.asarray(traj.theta[:, 0])))) < 0.5 * config.s_min  # the gate shuts on the way
    slope = float(jax.grad(cost)(zero))
    h = 1e-4
    fd = (float(cost(zero + h)) - float(cost(zero - h))) / (2 * h)
    assert np.isfinite(slope) and abs(fd) > 1e-6
    np.testing.assert_allclose(slope, fd, rtol=1e-5)
