"""Does a quasi-Newton polish help after the main job's Adam descent? (issue 11, item 2)

    python tuning/polish_lbfgs.py [--gains experiments/tuning/sp/gains.json] [--iterations 10]

Rebuilds the main job's full-horizon training loss (the options stored in the gains file), starts
optax's L-BFGS (zoom line search) from the tuned point and prints the loss, the held-out-free
training ISE θ1 and the wall time after each iteration, against the Adam result it starts from.
The gains are projected onto their bounds after each step (L-BFGS itself is unconstrained).
"""

import argparse
import json
import time
from pathlib import Path

import legjax


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gains", default="experiments/tuning/sp/gains.json")
    parser.add_argument("--iterations", type=int, default=10)
    args = parser.parse_args()
    legjax.configure_xla()
    import jax

    jax.config.update("jax_enable_x64", True)
    import optax

    from legjax.tune import _options_from_json
    from legjax.tuning import Tuner
    from legjax.tuning.objective import _loss

    data = json.loads(Path(args.gains).read_text())
    options = _options_from_json(data["options"])
    tuner = Tuner(options)
    tuner.initial()  # the same population search, hence the same normalisers
    objective = tuner.objective(1)
    phi = tuner.space.encode(legjax.gains_from_dict(options.scheme, data["gains"], options.order))

    def value(p):
        return _loss(objective.config, objective.space, objective.weights, objective.aggregate, None, objective.params,
                     objective.keys, objective.norm, p)[0]  # fmt: skip

    solver = optax.lbfgs()

    @jax.jit
    def step(p, opt_state):
        v, g = jax.value_and_grad(value)(p)
        updates, opt_state = solver.update(g, opt_state, p, value=v, grad=g, value_fn=value)
        return tuner.space.project(optax.apply_updates(p, updates)), opt_state, v

    opt_state = solver.init(phi)
    start = float(value(phi))
    print(f"Adam result (the main job): loss {start:.6g}")
    t0 = time.perf_counter()
    for i in range(args.iterations):
        phi, opt_state, _ = step(phi, opt_state)
        _, aux = objective(phi)
        print(f"L-BFGS {i + 1:2d}: loss {float(aux['loss']):.6g} ({float(aux['loss']) / start:.3f} of Adam's), "
              f"training ISE θ1 {float(aux['ise_theta1']):.4g}, {time.perf_counter() - t0:.1f} s")  # fmt: skip
    print(json.dumps(tuner.space.describe(phi)))


if __name__ == "__main__":
    main()
