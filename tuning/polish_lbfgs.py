"""Does a quasi-Newton polish help after the main job's Adam descent? (issue 11, item 2)

    python tuning/polish_lbfgs.py [--gains experiments/tuning/sp/gains.json] [--iterations 10]

Rebuilds the main job's full-horizon training loss (the options stored in the gains file), starts
optax's L-BFGS (zoom line search) from the tuned point and prints the loss, the held-out-free
training ISE θ1 and the wall time after each iteration, against the Adam result it starts from.
The gains are projected onto their bounds after each step (L-BFGS itself is unconstrained).
"""

import json
import sys
import time
from pathlib import Path

from legjax._cli import ArgumentParser, UsageError, announce_float64, fail, start_jax
from legjax.checks import InputError

PROG = "python tuning/polish_lbfgs.py"


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--gains", default="experiments/tuning/sp/gains.json", help="a tuning run's gains.json")
    parser.add_argument("--iterations", type=int, default=10, help="L-BFGS iterations (default 10)")
    try:
        args = parser.parse_args(argv)
        if args.iterations < 1:
            raise InputError(f"--iterations {args.iterations} must be ≥ 1")
        path = Path(args.gains)
        try:
            data = json.loads(path.read_text())
            stored = data["options"], data["gains"]
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as err:
            raise InputError(f"--gains {str(path)!r} is not a tuning run's gains.json (with 'options' and 'gains'): {err}") from None
        start_jax()
        import legjax
        from legjax.tune_args import options_from_json
        from legjax.tuning import Tuner

        try:
            options = options_from_json(stored[0])
        except TypeError as err:  # options of another format
            raise InputError(f"--gains {str(path)!r}: its options are not legjax.tune's: {err}") from None
        tuner = Tuner(options)
        tuned = legjax.gains_from_dict(options.scheme, stored[1], options.order)
        tuner.initial()  # the same population search, hence the same normalisers (silent; refuses a start that always diverges)
    except (UsageError, InputError) as err:
        return fail(PROG, str(err))
    announce_float64()
    import jax
    import optax

    from legjax.tuning.objective import _loss

    objective = tuner.objective(1)
    phi = tuner.space.encode(tuned)

    def value(p):
        return _loss(objective.gradient_config, objective.space, objective.weights, objective.aggregate, None, objective.params,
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
