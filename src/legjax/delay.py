"""Delay lines for the sensor delay D^s, the predictor's model delay D'^s and the control delay D^c.

A delay line is a circular buffer of static length; the delay itself (s) is a traced value, read
with linear interpolation between the two neighbouring samples (a fractional delay), so it can be
differentiated, vmapped and swept without recompiling (MODEL.md §5).
"""

import math

import jax
import jax.numpy as jnp


def buffer_length(max_delay: float, dt: float) -> int:
    """Samples a buffer needs to hold delays up to max_delay (s); 0 means no delay line."""
    if max_delay <= 0.0:
        return 0
    return math.ceil(max_delay / dt - 1e-9) + 2


def delay_init(length: int, value: jax.Array) -> jax.Array:
    """A buffer filled with the signal's initial value (the signal 'was' there before t = 0)."""
    return jnp.full((length,), value)


def delay_read(buffer: jax.Array, k: jax.Array, value: jax.Array, delay: jax.Array, dt: float) -> tuple[jax.Array, jax.Array]:
    """The signal `delay` seconds before step k, whose sample is `value`, read before that sample is
    written; and the buffer's content at slot k (the sample the write will replace).

    delay is clipped to what the buffer holds. Reading before writing lets the write that follows be
    the buffer's last use in a step, so XLA updates it in place instead of copying it.
    """
    length = buffer.shape[0]
    steps = jnp.clip(delay / dt, 0.0, float(length - 2))
    whole = jnp.floor(steps)
    frac = steps - whole
    i0 = (k - whole.astype(k.dtype)) % length
    i1 = (i0 - 1) % length
    b0, b1, replaced = buffer[jnp.stack([i0, i1, k % length])]  # one read of the old buffer
    newest = jnp.where(whole == 0.0, value, b0)  # i0 = k: the sample being written now
    return (1.0 - frac) * newest + frac * b1, replaced


def delay_write(buffer: jax.Array, k: jax.Array, value: jax.Array) -> jax.Array:
    """Store the sample of step k."""
    return buffer.at[k % buffer.shape[0]].set(value)

