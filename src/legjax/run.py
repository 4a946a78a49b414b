"""The Python counterpart of `python -m legjax.simulate`: one call, checked inputs, metrics out."""

import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from legjax.config import LADRC_SCHEMES, Config, Params, default_params, gains_from_dict
from legjax.io import load_gains_file
from legjax.metrics import compute_metrics, metrics_to_json
from legjax.rollout import Trajectory, rollout


class Run(NamedTuple):
    config: Config
    params: Params
    trajectory: Trajectory
    metrics: dict[str, Any]  # plain Python numbers, as `python -m legjax.simulate` prints them


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ValueError(f"seed={seed!r} must be an integer in [0, 2**32)")
    return seed


def configure(
    scheme: str,
    *,
    disturbance: str = "uniform",
    T: float = 30.0,
    dt: float = 1e-3,
    delay: float | None = None,
    control_delay: float = 0.0,
    saturation: bool | float | None = None,
    predictor: str = "oracle",
    gains: dict | str | os.PathLike | None = None,
    force_bandwidth: float | None = None,
    **options,
) -> tuple[Config, Params]:
    """Config and Params for a run, with every value checked (ValueError names the bad one).

    delay: the sensor delay D^s in seconds (also the predictor's D'^s); default 2 s for ladrc4
      and sp, 0 otherwise. control_delay: D^c (s) between the LADRC and the SMC.
    saturation: None for the scheme default, False for none, True for ±200 N·m, or a limit in N·m.
    gains: a mapping of every gain of the scheme, or the path of a JSON gains file. For the LADRC
      schemes the length of its ẑ(0) sets the LESO order N (N + 1 components) unless `order` is given.
    force_bandwidth: ω_f (rad/s) of the force sensor when force_sensor='lowpass' (default 200).
    options: further Config fields (order, sensor, leso, smc_reference, s_min, max_delay, …).
    """
    limit = None
    if saturation is not None and not isinstance(saturation, bool):
        if not isinstance(saturation, (int, float)) or not saturation > 0 or saturation != saturation:
            raise ValueError(f"saturation={saturation!r} must be True, False, None or a positive torque limit in N·m")
        limit, saturation = float(saturation), True
    for name, value in (("delay", delay), ("control_delay", control_delay)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0):
            raise ValueError(f"{name}={value!r} must be a number ≥ 0 (seconds)")
    if delay is not None and "max_delay" not in options and (delay > 0 or scheme in ("ladrc4", "sp")):
        options["max_delay"] = float(delay)
    if control_delay and "max_control_delay" not in options:
        options["max_control_delay"] = float(control_delay)
    if isinstance(gains, (str, os.PathLike)):
        gains = load_gains_file(gains, scheme)
    if scheme in LADRC_SCHEMES and isinstance(gains, dict) and "order" not in options:
        z0 = gains.get("z0")  # N + 1 components: a LADRC gains set carries its LESO order N
        if isinstance(z0, (list, tuple)) and len(z0) >= 2:
            options["order"] = len(z0) - 1
    config = Config(scheme=scheme, disturbance=disturbance, T=T, dt=dt, saturation=saturation, predictor=predictor, **options)
    params = default_params(config)
    if delay is not None:
        params = params._replace(sensor_delay=jnp.asarray(float(delay)), predictor_delay=jnp.asarray(float(delay)))
    params = params._replace(control_delay=jnp.asarray(float(control_delay)))
    if limit is not None:
        params = params._replace(torque_limit=jnp.asarray(limit))
    if force_bandwidth is not None:
        if isinstance(force_bandwidth, bool) or not isinstance(force_bandwidth, (int, float)) or not 0 < force_bandwidth < float("inf"):
            raise ValueError(f"force_bandwidth={force_bandwidth!r} must be a positive number of rad/s")
        if config.force_sensor != "lowpass":
            raise ValueError(f"force_bandwidth={force_bandwidth!r} applies only to force_sensor='lowpass', not {config.force_sensor!r}")
        params = params._replace(force_bandwidth=jnp.asarray(float(force_bandwidth)))
    if gains is not None:
        params = params._replace(gains=gains_from_dict(scheme, gains, config.order))
    return config, params


def run(scheme: str, *, seed: int = 0, t_settle: float | None = None, **kwargs) -> Run:
    """Simulate one scheme (see `configure` for the arguments) and compute its metrics (MODEL.md §7),
    with the ``_settled`` ones over t ≥ t_settle where it is given."""
    key = jax.random.PRNGKey(_seed(seed))
    config, params = configure(scheme, **kwargs)
    if t_settle is not None and not (isinstance(t_settle, (int, float)) and 0.0 <= t_settle < config.T):
        raise ValueError(f"t_settle={t_settle!r} must be a time in [0, T={config.T!r}) s")
    traj = rollout(config, params, key)
    return Run(config, params, traj, metrics_to_json(compute_metrics(traj, config.dt, t_settle)))
