"""Disturbance torques d(t) ∈ R² added to both joints (MODEL.md §4).

Kinds (static): ``none``; ``step`` (Simulink Step block: amplitude for t ≥ step_time);
``uniform`` (Uniform Random Number block: each joint U(−amplitude, amplitude), redrawn every
hold_time seconds); ``pulse`` (amplitude on [step_time, step_time + hold_time)).
Times are rounded to the nearest sample of the dt grid, so with the defaults the step starts
exactly at sample 1000 and the uniform draws change every 100 samples.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

DISTURBANCES = ("none", "step", "uniform", "pulse")


class DisturbanceParams(NamedTuple):
    amplitude: jax.Array  # (2,) N·m per joint
    step_time: jax.Array  # s (step and pulse onset)
    hold_time: jax.Array  # s (uniform sample-and-hold period; pulse width)


def default_disturbance() -> DisturbanceParams:
    """The Simulink block defaults: unit amplitude, step at 1 s, uniform samples held 0.1 s."""
    return DisturbanceParams(jnp.asarray([1.0, 1.0]), jnp.asarray(1.0), jnp.asarray(0.1))


def disturbance(kind: str, params: DisturbanceParams, key: jax.Array, k: jax.Array, dt: float) -> jax.Array:
    """d at sample k (time k·dt), held over the step that follows (zero-order hold), N·m.

    The uniform draw for hold interval j is `uniform(fold_in(key, j))`, so a trajectory depends only
    on the key, and hold_time stays a traced value (no shape depends on it).
    """
    mid = (k.astype(params.step_time.dtype) + 0.5) * dt  # midpoint rounds event times to the grid
    if kind == "none":
        return jnp.zeros_like(params.amplitude)
    if kind == "step":
        return jnp.where(mid >= params.step_time, params.amplitude, 0.0)
    if kind == "pulse":
        on = (mid >= params.step_time) & (mid < params.step_time + params.hold_time)
        return jnp.where(on, params.amplitude, 0.0)
    if kind == "uniform":
        interval = jnp.floor(mid / params.hold_time).astype(jnp.int32)
        u = jax.random.uniform(jax.random.fold_in(key, interval), (2,), dtype=params.amplitude.dtype, minval=-1.0, maxval=1.0)
        return params.amplitude * u
    raise ValueError(f"disturbance={kind!r} is not one of {DISTURBANCES}")
