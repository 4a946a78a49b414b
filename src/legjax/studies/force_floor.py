"""The force error that no causal controller avoids under a sampled force sensor.

On the wall the contact force is algebraic in the joint torques (MODEL.md §2): (J Jᵀ) f = n·(τ +
d − C L θ̇1 − G), so a change of the disturbance d moves f in the same instant, by n·Δd / (J Jᵀ).
The uniform disturbance draws a new value at the start of every hold interval, independent of all
that came before. A controller whose force sensor reads one sample late (`force_sensor` 'delay'
or 'lowpass'; the encoders see the state at t_k, before d_k acts) computes τ_k without it, so the
error of that first sample is e_k = p_k + n·d_k / (J Jᵀ), with p_k a function of the past. Then
E[e_k²] = E[p_k²] + Σ_j n_j² a_j² / 3 / (J Jᵀ)² for d_k,j ~ U(−a_j, a_j): the second term is the
floor, whatever the controller does before or after.

`force_floor` sums it over the first sample of every hold interval on the regular set
|sin θ1| ≥ s_min, along the reference θ1 = θ1d(t) (the trajectory of a controller that tracks it;
the one a real controller runs differs by its tracking error), on the true plant: a lower bound,
in expectation over the disturbance's draws, of the regular-set ISE f that `legjax.metrics`
reports. With ideal force sensing (the paper's) the loop is solved within the sample and the floor
does not apply. docs/tuning.md, "Where the force error sits", uses it.
"""

import jax
import jax.numpy as jnp

from legjax.checks import InputError
from legjax.config import Config, Params
from legjax.force_loop import force_row
from legjax.plant import reduced_terms
from legjax.reference import reference
from legjax.regular_set import is_regular


def hold_starts(config: Config, params: Params) -> jax.Array:
    """(n_steps + 1,) bool: the samples at which the uniform disturbance draws a new value (the
    first sample of each hold interval, k = 0 included), as `legjax.disturbance` indexes them."""
    k = jnp.arange(config.n_steps + 1)
    mid = (k.astype(params.x0.dtype) + 0.5) * config.dt
    interval = jnp.floor(mid / params.disturbance.hold_time)
    return jnp.concatenate([jnp.ones((1,), bool), interval[1:] != interval[:-1]])


def force_floor(config: Config, params: Params, theta1: jax.Array | None = None) -> jax.Array:
    """E[Σ_k e_f(t_k)² dt] over the hold starts k on the regular set that no causal controller with
    a force sensor one sample late goes below (N²·s; the module docstring), along `theta1`
    ((n_steps + 1,) rad, a rollout's; default the reference θ1d(t)). 0 for a disturbance other
    than 'uniform'. Raises ValueError for ideal force sensing, where it does not hold."""
    if config.force_sensor == "ideal":
        raise InputError("force_floor holds for a sampled force sensor ('delay' or 'lowpass'), not force_sensor='ideal'")
    dtype = params.x0.dtype
    if config.disturbance != "uniform":
        return jnp.zeros((), dtype)
    if theta1 is None:
        t = jnp.arange(config.n_steps + 1).astype(dtype) * config.dt
        theta1 = jax.vmap(lambda t: reference(params.reference, t).theta1)(t)
    # n and J Jᵀ depend on the configuration alone (M(θ), J(θ)), not on θ̇1.
    terms = jax.vmap(lambda x1: reduced_terms(params.plant, (x1, jnp.zeros_like(x1))))(theta1)
    n, jjt = force_row(terms)
    a = params.disturbance.amplitude
    variance = (n[0] ** 2 * a[0] ** 2 + n[1] ** 2 * a[1] ** 2) / 3.0 / jjt**2
    counted = hold_starts(config, params) & is_regular(theta1, config.s_min)
    return jnp.sum(jnp.where(counted, variance, 0.0)) * config.dt
