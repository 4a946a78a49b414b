"""Reference trajectories of Section 5: θ1d = 0.5 + 0.8 sin t, θ2d = π − 2θ1d, f_d = 50 cos t.

MODEL.md §9's `realistic` scenarios vary the amplitude, frequency and phase: θ1d = offset +
a sin(ωt + φ), f_d = F cos(ωt + φ). φ = 0 is the paper's reference, bit for bit.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.plant import knee_angle
from legjax.trig import sincos


class ReferenceParams(NamedTuple):
    """θ1d(t) = offset + amplitude·sin(ω t + phase) (rad) and f_d(t) = force_amplitude·cos(ω t + phase) (N)."""

    offset: jax.Array
    amplitude: jax.Array
    omega: jax.Array  # rad/s
    force_amplitude: jax.Array
    phase: jax.Array = 0.0  # rad


class Reference(NamedTuple):
    theta1: jax.Array  # θ1d (rad)
    dtheta1: jax.Array  # θ̇1d (rad/s), analytic
    ddtheta1: jax.Array  # θ̈1d (rad/s²), analytic
    theta: jax.Array  # (2,) θd = (θ1d, π − 2θ1d), which satisfies Ψ(θd) = 0
    f: jax.Array  # f_d (N)


def default_reference() -> ReferenceParams:
    return ReferenceParams(jnp.asarray(0.5), jnp.asarray(0.8), jnp.asarray(1.0), jnp.asarray(50.0), jnp.asarray(0.0))


def reference(params: ReferenceParams, t: jax.Array) -> Reference:
    """The references and their analytic time derivatives at time t (s)."""
    s, c = sincos(params.omega * t + params.phase)
    theta1 = params.offset + params.amplitude * s
    return Reference(
        theta1=theta1,
        dtheta1=params.amplitude * params.omega * c,
        ddtheta1=-params.amplitude * params.omega**2 * s,
        theta=jnp.stack([theta1, knee_angle(theta1)]),
        f=params.force_amplitude * c,
    )


def theta1_derivatives(params: ReferenceParams, ref: Reference, n: int) -> tuple:
    """θ1d's time derivatives of orders 1 … n, from `ref` (the references at the same t) by the
    sinusoid's recurrence θ1d^(i+2) = −ω² θ1d^(i)."""
    out = [ref.dtheta1, ref.ddtheta1][:n]
    for i in range(2, n):
        out.append(-(params.omega**2) * out[i - 2])
    return tuple(out)
