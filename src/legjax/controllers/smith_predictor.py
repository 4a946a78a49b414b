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


def smith_measurement(y: jax.Array, y_hat: jax.Array, y_hat_delayed: jax.Array) -> jax.Array:
    """The LESO input of the LADRC-SMC-SP scheme: ŷ + (y − ŷ(t − D's))."""
    return y_hat + (y - y_hat_delayed)
