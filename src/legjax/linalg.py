"""Products of tiny vectors and matrices, written as unrolled elementwise sums.

Inside the rollout's `lax.scan` every `dot` is a library call of its own on XLA:CPU, while
elementwise arithmetic fuses into the few kernels that make up a step. For the 2- to 5-element
operands of this model the unrolled form is the same arithmetic, with the same rounding, and a
step several times faster (docs/performance.md).
"""

import jax


def vdot(a: jax.Array, b: jax.Array) -> jax.Array:
    """Σ_j a[j]·b[j] for 1-D a and b of one small static length."""
    out = a[0] * b[0]
    for j in range(1, a.shape[0]):
        out = out + a[j] * b[j]
    return out


def matvec(m: jax.Array, v: jax.Array) -> jax.Array:
    """m @ v for a small (n, k) matrix and a (k,) vector."""
    out = m[:, 0] * v[0]
    for j in range(1, v.shape[0]):
        out = out + m[:, j] * v[j]
    return out
