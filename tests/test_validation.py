"""Every bad input is refused with a ValueError naming it, before anything is compiled."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import legjax
from legjax.rollout import _rollout


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(scheme="pid"), "scheme='pid'"),
        (dict(scheme="smc", dt=0.0), "dt=0.0"),
        (dict(scheme="smc", dt=-1e-3), "dt=-0.001"),
        (dict(scheme="smc", dt=math.nan), "dt=nan"),
        (dict(scheme="smc", T=0.0), "T=0.0"),
        (dict(scheme="smc", T=1.0005), "whole number of steps"),
        (dict(scheme="smc", T=math.inf), "T=inf"),
        (dict(scheme="smc", disturbance="gust"), "disturbance='gust'"),
        (dict(scheme="smc", predictor="model"), "predictor='model'"),
        (dict(scheme="sp", predictor="perfect"), "predictor='perfect'"),
        (dict(scheme="ladrc", order=0), "order=0"),
        (dict(scheme="ladrc", order=2.5), "order=2.5"),
        (dict(scheme="smc", order=2), "order=2 applies only to the LADRC schemes"),
        (dict(scheme="mpc", order=4), "scheme 'mpc' has no LESO: leave order None"),
        (dict(scheme="rhmpc", order=4), "order=4 applies only to the LADRC schemes"),
        (dict(scheme="sp", order=None, max_delay=-1.0), "max_delay=-1.0"),
        (dict(scheme="mpc", max_delay=1.0), "no sensor or delay"),
        (dict(scheme="sp", max_delay=-1.0), "max_delay=-1.0"),
        (dict(scheme="sp", leso="tustin"), "leso='tustin'"),
        (dict(scheme="sp", saturation="yes"), "saturation='yes'"),
        (dict(scheme="sp", s_min=1.5), "s_min=1.5"),
    ],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace("[", r"\[")):
        legjax.Config(**kwargs)


def test_order_is_the_ladrc_order_and_none_for_the_other_schemes():
    """Config.order is the LESO order N: Table 2's (2, 4, 4) by default for ladrc, ladrc4 and sp,
    None for mpc, smc and rhmpc, which have none; either way Config stays hashable (jit's static key)."""
    orders = {scheme: legjax.Config(scheme).order for scheme in legjax.SCHEMES}
    assert orders == {"mpc": None, "smc": None, "ladrc": 2, "ladrc4": 4, "sp": 4, "rhmpc": None}
    assert legjax.Config("sp", order=2).order == 2 and legjax.Config("smc", order=None) == legjax.Config("smc")
    assert len({hash(legjax.Config(scheme)) for scheme in legjax.SCHEMES}) == len(legjax.SCHEMES)
    assert legjax.gains_to_dict(legjax.default_params(legjax.Config("smc")).gains) == legjax.gains_to_dict(legjax.table2_gains("smc"))
    assert legjax.default_params(legjax.Config("sp", order=2)).gains.z0.shape == (3,)


def _with_gain(scheme, **gains):
    config = legjax.Config(scheme, T=3.0)
    params = legjax.default_params(config)
    return config, params._replace(gains=params.gains._replace(**{k: jnp.asarray(v) for k, v in gains.items()}))


@pytest.mark.parametrize(
    "scheme,gain,value,match",
    [
        ("sp", "b0", 0.0, "gain b0=0.0 must be > 0"),
        ("sp", "b0", -3.0, "gain b0=-3.0"),
        ("sp", "omega_o", 0.0, "gain omega_o"),
        ("ladrc", "omega_c", -1.0, "gain omega_c"),
        ("smc", "Kf", 0.0, "gain Kf"),
        ("smc", "Delta", -0.3, "gain Delta"),
        ("smc", "Kp", [5.0, 0.0], "gain Kp"),
        ("smc", "Kp", [5.0, 2.0, 1.0], r"gain Kp has shape \(3,\)"),
        ("sp", "z0", [0.0, 0.0, 1.0], r"gain z0 has shape \(3,\), expected \(5,\)"),
        ("mpc", "k2", math.nan, "gain k2=nan must be finite"),
        ("ladrc", "b0", math.inf, "gain b0=inf must be finite"),
    ],
)
def test_bad_gains_are_refused_before_compiling(scheme, gain, value, match):
    config, params = _with_gain(scheme, **{gain: value})
    before = _rollout._cache_size()
    with pytest.raises(ValueError, match=match):
        legjax.rollout(config, params)
    assert _rollout._cache_size() == before


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(sensor_delay=40.0), "sensor_delay=40.0 s is longer than the horizon"),
        (dict(sensor_delay=-1.0), "sensor_delay=-1.0 s must be ≥ 0"),
        (dict(sensor_delay=2.5), "exceeds Config.max_delay=2.0"),
        (dict(predictor_delay=math.nan), "predictor_delay=nan must be finite"),
        (dict(control_delay=0.1), "exceeds Config.max_control_delay=0.0"),
        (dict(torque_limit=0.0), "torque_limit=0.0"),
        (dict(x0=[1.5, 0.0, 0.0]), r"x0 has shape \(3,\)"),
        (dict(x0=[math.nan, 0.0]), "x0=.*must be finite"),
    ],
)
def test_bad_params(change, match):
    config = legjax.Config("sp", T=10.0)
    params = legjax.default_params(config)._replace(**{k: jnp.asarray(v) for k, v in change.items()})
    with pytest.raises(ValueError, match=match):
        legjax.rollout(config, params)


def test_bad_plant_and_disturbance():
    config = legjax.Config("smc", T=3.0)
    params = legjax.default_params(config)
    with pytest.raises(ValueError, match=r"plant.p=.*must be finite"):
        legjax.rollout(config, params._replace(plant=params.plant._replace(p=jnp.asarray([2.35, 0.9, math.nan, 1.75, 1.0]))))
    with pytest.raises(ValueError, match=r"nominal.p=.*p1 \+ p2 > 2·p3"):
        legjax.rollout(config, params._replace(nominal=params.nominal._replace(p=jnp.asarray([0.5, 0.5, 1.0, 1.75, 1.0]))))
    with pytest.raises(ValueError, match="disturbance.hold_time"):
        legjax.rollout(config, params._replace(disturbance=params.disturbance._replace(hold_time=jnp.asarray(0.0))))
    with pytest.raises(ValueError, match="gains of type SMCGains do not fit scheme 'sp'"):
        legjax.rollout(legjax.Config("sp", T=3.0), legjax.default_params(legjax.Config("sp", T=3.0))._replace(gains=params.gains))


def test_gains_mapping_keys():
    good = legjax.gains_to_dict(legjax.table2_gains("sp"))
    assert legjax.gains_from_dict("sp", good).b0 == 100.0
    with pytest.raises(ValueError, match=r"unknown gain\(s\) \['Kd'\]"):
        legjax.gains_from_dict("sp", {**good, "Kd": 1.0})
    partial = dict(good)
    del partial["omega_c"]
    with pytest.raises(ValueError, match=r"missing gain\(s\) \['omega_c'\]"):
        legjax.gains_from_dict("sp", partial)
    with pytest.raises(ValueError, match="gain b0='fast' is not a number"):
        legjax.gains_from_dict("sp", {**good, "b0": "fast"})


def test_gains_files(tmp_path):
    good = {"scheme": "smc", "gains": legjax.gains_to_dict(legjax.table2_gains("smc"))}
    path = tmp_path / "g.json"
    path.write_text(json.dumps(good))
    assert float(legjax.configure("smc", gains=path)[1].gains.Kf) == 140.0
    with pytest.raises(ValueError, match="is for scheme 'smc', not 'sp'"):
        legjax.configure("sp", gains=path)
    with pytest.raises(ValueError, match="does not exist"):
        legjax.configure("smc", gains=tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="is not valid JSON"):
        legjax.configure("smc", gains=tmp_path / "bad.json")
    (tmp_path / "nan.json").write_text('{"Kp": [5, 2], "Kf": NaN, "Delta": 0.3}')
    with pytest.raises(ValueError, match="NaN is not allowed"):
        legjax.configure("smc", gains=tmp_path / "nan.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="must hold a JSON object"):
        legjax.configure("smc", gains=tmp_path / "list.json")


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(seed=-1), "seed=-1"),
        (dict(seed=2.5), "seed=2.5"),
        (dict(delay=-0.5), "delay=-0.5"),
        (dict(saturation=-200.0), "saturation=-200.0"),
        (dict(control_delay=math.nan), "control_delay=nan"),
    ],
)
def test_bad_run_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        legjax.run("sp", T=3.0, **kwargs)


def test_traced_values_skip_value_checks_but_not_shapes():
    import jax

    config = legjax.Config("smc", T=0.01)
    params = legjax.default_params(config)
    out = jax.jit(lambda p: legjax.rollout(config, p).theta)(params)
    assert np.all(np.isfinite(np.asarray(out)))
    bad = params._replace(x0=jnp.zeros(3))
    with pytest.raises(ValueError, match=r"x0 has shape \(3,\)"):
        jax.jit(lambda p: legjax.rollout(config, p).theta)(bad)
