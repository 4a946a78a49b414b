"""Config.force_reference 'matched': the SMC's force feedback compares the sampled force f_m with
f̄_d, f_d put through the force sensor's own model, instead of with f_d (docs/model.md, "Force
sensing"). A sensor that lags makes the loop track its lag, f − f_d ≈ ḟ_d·(1/ω_f + dt/2); the
matched reference takes the lag out. The step itself is checked against the NumPy reference
implementation in tests/test_against_reference.py.

One smc Config per choice: the integral force law (which drives the compared error to zero), the
lowpass sensor at 50 rad/s (a lag large enough to measure on 4 s), no disturbance.
"""

import jax
import numpy as np
import pytest
from gains_files import replayed_config

import legjax
from legjax.checks import InputError

OMEGA_F = 50.0
GAINS = {**legjax.gains_to_dict(legjax.table2_gains("smc")), "Kf": 5.0, "Ki": 200.0}


def _run(force_reference, **options):
    return legjax.run("smc", T=4.0, disturbance="none", force_sensor="lowpass", force_bandwidth=OMEGA_F, force_law="integral",
                      force_reference=force_reference, gains=GAINS, **options)  # fmt: skip


def _lag_slope(trajectory) -> float:
    """The least-squares slope of f − f_d against ḟ_d over t ≥ 2 s on the regular set."""
    t, f, f_d = (np.asarray(v) for v in (trajectory.t, trajectory.f, trajectory.f_ref))
    window = (t >= 2.0) & np.asarray(trajectory.regular)
    rate = -50.0 * np.sin(t)  # ḟ_d of f_d = 50 cos t
    return float(np.polyfit(rate[window], (f - f_d)[window], 1)[0])


def test_matched_reference_removes_the_sensors_lag_from_the_force_tracking():
    lag = 1.0 / OMEGA_F + 0.5e-3  # the filter's lag and half a sample of the one-step-late read
    direct, matched = _run("direct"), _run("matched")
    assert not bool(direct.trajectory.diverged) and not bool(matched.trajectory.diverged)
    assert _lag_slope(direct.trajectory) == pytest.approx(lag, rel=0.1)
    assert abs(_lag_slope(matched.trajectory)) < 0.02 * lag
    # The position loop does not see the change: the same θ1 to well below its tracking error.
    np.testing.assert_allclose(np.asarray(matched.trajectory.theta[:, 0]), np.asarray(direct.trajectory.theta[:, 0]), atol=1e-4)
    assert matched.metrics["ise_f"] < 0.2 * direct.metrics["ise_f"]


def test_with_the_ideal_sensor_matched_is_direct_bit_for_bit():
    runs = [legjax.run("smc", T=1.0, force_reference=choice) for choice in ("direct", "matched")]
    for a, b in zip(jax.tree_util.tree_leaves(runs[0].trajectory), jax.tree_util.tree_leaves(runs[1].trajectory)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_choice_is_checked_and_replayed_from_a_gains_file(tmp_path):
    with pytest.raises(InputError, match=r"force_reference='bogus' is not one of \['direct', 'matched'\]"):
        legjax.Config("smc", force_reference="bogus")
    with pytest.raises(InputError, match="force_reference='matched' applies only to the schemes with an SMC, not 'mpc'"):
        legjax.Config("mpc", force_sensor="lowpass", force_reference="matched")
    structure = {"force_law": "integral", "force_reference": "matched"}
    config = replayed_config(tmp_path, GAINS, structure)
    assert (config.force_law, config.force_reference) == ("integral", "matched")
    assert replayed_config(tmp_path, GAINS, structure, force_reference="direct").force_reference == "direct"  # told otherwise


def test_the_force_losss_gradient_in_k_f_and_k_i_under_the_matched_reference_matches_differences():
    """K_f multiplies f̄_d − f_m and K_i integrates it: both derivatives pass through the matched term."""
    config, params = legjax.configure("smc", T=1.0, disturbance="none", force_sensor="lowpass", force_bandwidth=OMEGA_F,
                                      force_law="integral", force_reference="matched", gains=GAINS)  # fmt: skip
    key = jax.random.PRNGKey(0)

    def ise_f(kf, ki):
        gains = params.gains._replace(Kf=kf, Ki=ki)
        return legjax.rollout_metrics(config, params._replace(gains=gains), key)["ise_f_smooth"]

    kf, ki = params.gains.Kf, params.gains.Ki
    grads = jax.jit(jax.grad(ise_f, argnums=(0, 1)))(kf, ki)
    value = jax.jit(ise_f)
    for i, (g, x) in enumerate(zip(grads, (kf, ki))):
        h = 1e-5 * float(x)
        step = [(h if j == i else 0.0) for j in range(2)]
        fd = (float(value(kf + step[0], ki + step[1])) - float(value(kf - step[0], ki - step[1]))) / (2 * h)
        assert float(g) == pytest.approx(fd, rel=1e-5), (i, float(g), fd)
        assert fd != 0.0
