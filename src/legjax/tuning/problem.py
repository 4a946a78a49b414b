"""The tuning problem as `legjax.tune` sets it up, for measuring its cost (`legjax.bench`,
`tuning/gradient_cost.py`): the loss and the tuner's jitted gradient at Table 2's point.
"""

from collections.abc import Callable

import jax

from legjax.tuning.batches import keys_of
from legjax.tuning.objective import Weights, aggregate_losses, batch_metrics, loss_from_metrics, make_objective
from legjax.tuning.options import TuneOptions


def gradient_problem(scheme: str, T: float, batch: int, tune: tuple[str, ...] | None = None) -> tuple[jax.Array, Callable, Callable]:
    """The tuning loss of `scheme` as `legjax.tune` sets it up (Table 2 start, one stage of horizon
    T, `batch` training seeds), for measuring its cost: (φ, loss(φ, checkpoint=None),
    objective(mode, delay_adjoint)), objective being the tuner's jitted gradient of `make_objective`.
    Reverse mode differentiates the delay lines by JAX's transpose unless told 'history' (the
    tuner's own choice, `Objective`): issue 10's figures, which this problem measures, are the
    transpose's."""
    from legjax.tuning.objective import normalisers

    options = TuneOptions(scheme, tune=tune, T=T, short_T=T, batch=batch)
    config, params = options.setup(T)
    space = options.space()
    keys = keys_of(options.train_seeds)
    norm = normalisers(config, params, keys)

    def loss(phi, checkpoint=None):
        m = batch_metrics(config, params._replace(gains=space.decode(phi, params.gains)), keys, checkpoint)
        return aggregate_losses(loss_from_metrics(m, Weights(), norm), m["diverged"])

    def objective(mode: str, delay_adjoint: str = "transpose"):  # jitted over φ alone: .lower(φ).compile() gives φ ↦ (gradient, aux)
        evaluate = make_objective(config, params, space, keys, Weights(), norm, mode, delay_adjoint=delay_adjoint)
        return jax.jit(lambda phi: evaluate(phi))

    return space.encode(params.gains), loss, objective
