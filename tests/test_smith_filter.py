"""The filtered Smith predictor (Config.smith_filter, gain Tf) and gains files that carry their structure."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import lfilter

import legjax
from legjax.controllers.smith_predictor import filtered_correction
from legjax.metrics import rollout_metrics


def test_the_filter_is_the_backward_euler_lowpass():
    """Against scipy's IIR filter of the same difference equation: c_f,k = (1 − α) c_f,k−1 + α c_k,
    α = dt/(Tf + dt), started at c_0."""
    rng = np.random.default_rng(1)
    c = rng.normal(size=400)
    dt, Tf = 1e-3, 0.05
    alpha = dt / (Tf + dt)
    out, prev = [], c[0]
    for value in c:
        prev = float(filtered_correction(jnp.asarray(prev), jnp.asarray(value), jnp.asarray(Tf), dt))
        out.append(prev)
    expected, _ = lfilter([alpha], [1.0, -(1.0 - alpha)], c, zi=[(1.0 - alpha) * c[0]])
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    # Tf = 0 passes the correction through; the DC gain is 1 (a load's offset passes).
    assert float(filtered_correction(jnp.asarray(3.0), jnp.asarray(-2.0), jnp.asarray(0.0), dt)) == -2.0


def test_tf_zero_is_the_unfiltered_predictor_and_a_filter_changes_the_loop():
    plain_config = legjax.Config("sp", T=3.0, predictor="oracle", max_delay=2.2)
    config = legjax.Config("sp", T=3.0, predictor="oracle", smith_filter=True, max_delay=2.2)
    base = legjax.default_params(plain_config)._replace(sensor_delay=jnp.asarray(2.2))
    plain = legjax.rollout(plain_config, base)
    zero = legjax.rollout(config, base)
    np.testing.assert_allclose(np.asarray(zero.measurement), np.asarray(plain.measurement), rtol=0, atol=1e-12)
    filtered = legjax.rollout(config, base._replace(gains=base.gains._replace(Tf=jnp.asarray(1.0))))
    assert np.max(np.abs(np.asarray(filtered.measurement) - np.asarray(plain.measurement))) > 1e-4


def test_tf_gradient_matches_finite_differences():
    config = legjax.Config("sp", T=2.5, predictor="oracle", smith_filter=True, max_delay=2.2)
    base = legjax.default_params(config)._replace(sensor_delay=jnp.asarray(2.2))

    def loss(tf):
        return rollout_metrics(config, base._replace(gains=base.gains._replace(Tf=tf)))["ise_theta1"]

    tf, h = jnp.asarray(0.5), 1e-4
    grad = float(jax.jit(jax.grad(loss))(tf))
    fd = (float(loss(tf + h)) - float(loss(tf - h))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5, abs=1e-12)
    assert grad != 0.0


def test_tf_needs_the_switch():
    params = legjax.default_params(legjax.Config("sp"))
    with pytest.raises(ValueError, match=r"gain Tf=1\.0 needs Config\(smith_filter=True\)"):
        legjax.rollout(legjax.Config("sp", T=1.0), params._replace(gains=params.gains._replace(Tf=jnp.asarray(1.0))))
    with pytest.raises(ValueError, match="smith_filter=True applies only to scheme 'sp'"):
        legjax.Config("ladrc4", smith_filter=True)


def test_a_gains_file_replays_with_the_structure_it_was_tuned_with(tmp_path):
    gains = legjax.gains_to_dict(legjax.table2_gains("sp", 2))
    gains.update(Ki=50.0, Tf=2.0, z0=[0.0, 0.0, 0.0])
    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"scheme": "sp", "gains": gains, "structure": {"z0_mode": "relative", "force_law": "integral",
                                                                              "smith_filter": True}}))  # fmt: skip
    config, params = legjax.configure("sp", gains=path)
    assert (config.order, config.z0_mode, config.force_law, config.smith_filter) == (2, "relative", "integral", True)
    assert float(params.gains.Tf) == 2.0
    # Without the structure, K_i and T_f ≠ 0 still say which law and predictor they are for; ẑ(0)'s mode cannot be told.
    path.write_text(json.dumps({"scheme": "sp", "gains": gains}))
    config, _ = legjax.configure("sp", gains=path)
    assert (config.z0_mode, config.force_law, config.smith_filter) == ("absolute", "integral", True)
    # An explicit option wins over the file's.
    config, _ = legjax.configure("sp", gains=path, z0_mode="relative")
    assert config.z0_mode == "relative"
