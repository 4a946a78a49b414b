"""The Smith predictor of Eqs. (29)-(30) around the fourth-order LADRC-SMC.

The LESO measures ŷ + (y − delay_{D's}(ŷ)): the predictor's undelayed output ŷ = S'(·), corrected
by the mismatch between the real delayed measurement y and the predictor's own delayed output.
With a perfect model the correction vanishes and the loop sees no delay (Eq. 30).

Two sources of the predictor's hip angle (MODEL.md §6):
- ``oracle``: the true undelayed θ1, the paper's structure; realisable only in simulation.
- ``model``: θ̂1 of a nominal copy of the inner loop (nominal plant + the same SMC, no
  disturbance) driven by the LADRC output; the rollout integrates it beside the plant.
"""

import jax

PREDICTORS = ("oracle", "model")


def filtered_correction(previous: jax.Array, correction: jax.Array, Tf: jax.Array, dt: float) -> jax.Array:
    """The filtered Smith predictor's correction (Normey-Rico and Camacho): y − ŷ(t − D') through
    a first-order lowpass of time constant Tf (s), backward Euler, c_f,k = c_f,k−1 + α (c_k − c_f,k−1)
    with α = dt/(Tf + dt). The delay error's signature, y − ŷ(t − D') ≈ ŷ(t − D) − ŷ(t − D') at the
    reference's frequency, is attenuated by ≈ 1/(ω Tf) while a load's or a bias's offset passes:
    the predictor's known sensitivity to delay error (docs/model.md). Tf = 0 passes c through."""
    alpha = dt / (Tf + dt)
    return previous + alpha * (correction - previous)


def smith_measurement(y: jax.Array, y_hat: jax.Array, y_hat_delayed: jax.Array) -> jax.Array:
    """The LESO input of the LADRC-SMC-SP scheme: ŷ + (y − ŷ(t − D's))."""
    return y_hat + (y - y_hat_delayed)
