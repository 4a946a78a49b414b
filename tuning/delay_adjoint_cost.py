"""The tuner's own sp gradient with the delay lines' two reverse-mode adjoints (Objective.delay_adjoint).

    python tuning/delay_adjoint_cost.py [--gains experiments/tuning/sp_realistic/gains.json]

For `python -m legjax.tune --scheme sp`'s own problem (TuneOptions.recommended: the realistic
family, 8 scenarios, its 15 leaves) at the horizon of each stage, at the given gains (Table 2, the
tuner's start, diverges on every training scenario, so its gradient is NaN): the loss, forward mode,
reverse mode through JAX's transpose of the delay lines and reverse mode with the 'history' adjoint
(`legjax.delay`; the tuner's default for sp); each its time (median of 3 after compilation), XLA's
temporary memory and compile time, and how far the history gradient is from forward mode's.
"""

import sys

from legjax._cli import start_jax


def main(argv: list[str]) -> int:
    gains = argv[argv.index("--gains") + 1] if "--gains" in argv else "experiments/tuning/sp_realistic/gains.json"
    start_jax(cache=False)
    import jax
    import jax.numpy as jnp

    from legjax.bench.suite import compile_time, median_time, temp_memory_mb
    from legjax.gains import gains_from_dict
    from legjax.io import load_gains_file
    from legjax.tuning.optimize import Tuner
    from legjax.tuning.options import TuneOptions

    options = TuneOptions.recommended("sp")
    tuner = Tuner(options)
    order = int(jnp.shape(tuner.params.gains.z0)[0]) - 1  # the LESO order N the tuner runs (ẑ has N + 1 states)
    phi = jnp.asarray(tuner.space.encode(gains_from_dict("sp", load_gains_file(gains, "sp"), order)))
    print(f"sp, {options.batch} {options.scenario} scenarios, {phi.shape[0]} leaves, at {gains}\n")
    print("| T (s) | program | time (s) | × the loss | XLA temp (MB) | compile (s) |")
    print("|---|---|---|---|---|---|")
    for stage in sorted({tuner.stage(0), tuner.stage(options.steps - 1)}):
        T = tuner.horizon(stage)
        objective = tuner.objective(stage)
        programs = {"loss": objective.programs(phi, 1)[0],
                    "forward mode": objective._replace(mode="forward").programs(phi)[-1],
                    "reverse mode, JAX's transpose": objective._replace(mode="reverse", delay_adjoint="transpose").programs(phi)[-1],
                    "reverse mode, history adjoint": objective._replace(mode="reverse", delay_adjoint="history").programs(phi)[-1]}  # fmt: skip
        times, gradients = {}, {}
        for name, (fn, *args) in programs.items():
            compiled, seconds = compile_time(fn, *args)
            times[name] = median_time(lambda fn=fn, args=args: fn(*args), 3)
            gradients[name] = jax.tree_util.tree_leaves(fn(*args))[0]
            print(f"| {T:g} | {name} | {times[name]:.3f} | {times[name] / times['loss']:.2f} | {temp_memory_mb(compiled):.0f} | {seconds:.1f} |", flush=True)
        forward, hist = gradients["forward mode"], gradients["reverse mode, history adjoint"]
        print(f"| {T:g} | history against forward: ‖Δg‖/‖g‖ | {float(jnp.linalg.norm(hist - forward) / jnp.linalg.norm(forward)):.1e} | | | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
