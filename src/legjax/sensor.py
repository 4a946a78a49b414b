"""The second-order joint-angle sensor of Eq. (30): S(s) = c1 / (c2 s² + c3 s + c4)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.discretize import discretize


class SensorParams(NamedTuple):
    c: jax.Array  # (4,) [c1, c2, c3, c4]; the paper's [5, 1, 3, 5] has unit DC gain c1/c4


def default_sensor() -> SensorParams:
    return SensorParams(jnp.asarray([5.0, 1.0, 3.0, 5.0]))


def sensor_matrices(params: SensorParams) -> tuple[jax.Array, jax.Array]:
    """State space of S with state (y, ẏ): c2 ÿ + c3 ẏ + c4 y = c1 x."""
    c1, c2, c3, c4 = params.c[0], params.c[1], params.c[2], params.c[3]
    zero, one = jnp.zeros_like(c1), jnp.ones_like(c1)
    A = jnp.stack([jnp.stack([zero, one]), jnp.stack([-c4 / c2, -c3 / c2])])
    B = jnp.stack([zero, c1 / c2])[:, None]
    return A, B


def sensor_discrete(params: SensorParams, dt: float) -> tuple[jax.Array, jax.Array]:
    """Exact zero-order-hold (Φ, Γ) of the sensor; Γ is (2,)."""
    phi, gamma = discretize(*sensor_matrices(params), dt, "zoh")
    return phi, gamma[:, 0]


def sensor_at_rest(params: SensorParams, x0: jax.Array) -> jax.Array:
    """Sensor state at rest for a constant input x0: (c1/c4·x0, 0), i.e. y = x0 for unit DC gain."""
    return jnp.stack([params.c[0] / params.c[3] * x0, jnp.zeros_like(x0)])
