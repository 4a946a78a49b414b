"""Measure the cost of one gradient of the tuning loss: forward and reverse mode, time and memory.

    python tuning/gradient_cost.py [--scheme sp] [--batch 4] [--repeats 3]

Times are medians of --repeats calls after compilation, on this machine, in one process. Memory is
XLA's own account of the compiled program's temporary buffers (`memory_analysis()`), which is
deterministic, for horizons of 10, 20 and 30 s: a number that grows in proportion to T stores
every step.
"""

import statistics
import sys
import time

from legjax._cli import ArgumentParser, UsageError, announce_float64, fail, start_jax
from legjax.checks import InputError

PROG = "python tuning/gradient_cost.py"
HORIZONS = (10.0, 20.0, 30.0)


def main(argv: list[str] | None = None) -> int:
    from legjax.gains import SCHEMES

    p = ArgumentParser(prog=PROG, description="Time one gradient of the tuning loss, forward and reverse mode.")
    p.add_argument("--scheme", default="sp", choices=SCHEMES)
    p.add_argument("--batch", type=int, default=4, help="training rollouts in the loss (default 4)")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats per figure (default 7)")
    p.add_argument("--tune", default="omega_o,omega_c,b0,Kp,Kf,Delta",
                   help="tuned leaves (default: the 7 gains of Table 2, as the bench; 'default' for the tuner's own set)")
    try:
        args = p.parse_args(argv)
        if args.repeats < 1:
            raise InputError(f"--repeats {args.repeats} must be ≥ 1")
        start_jax()
        from legjax.tuning.options import TuneOptions

        tune = None if args.tune == "default" else tuple(args.tune.split(","))
        options = TuneOptions(args.scheme, tune=tune, T=max(HORIZONS), short_T=max(HORIZONS), batch=args.batch)
        options.check()
        options.space()  # the tuned leaves exist
    except (UsageError, InputError) as err:
        return fail(PROG, str(err))
    announce_float64()
    import jax

    from legjax.scan import default_checkpoint
    from legjax.tuning.problem import gradient_problem

    print(f"scheme {args.scheme}, batch {args.batch}, tuned {args.tune}, devices {jax.devices()}")
    print("| T (s) | what | compile (s) | median (ms) | ratio to loss | XLA temp memory (MB) |")
    print("|---|---|---|---|---|---|")
    for T in HORIZONS:
        phi, loss, objective = gradient_problem(args.scheme, T, args.batch, tune)
        candidates = {
            "loss (forward pass)": jax.jit(loss),
            "reverse, checkpointed": objective("reverse"),
            "reverse, checkpointed, history adjoint": objective("reverse", "history"),
            "reverse, no checkpoint": jax.jit(jax.grad(loss)),
            "forward mode (jacfwd)": objective("forward"),
        }
        base = None
        for name, fn in candidates.items():
            t0 = time.perf_counter()
            compiled = fn.lower(phi).compile()
            compile_s = time.perf_counter() - t0
            memory = compiled.memory_analysis()
            temp = getattr(memory, "temp_size_in_bytes", float("nan")) / 1e6
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(phi))
                times.append(time.perf_counter() - t0)
            median = statistics.median(times)
            base = base or median
            print(f"| {T:g} | {name} | {compile_s:.1f} | {median * 1e3:.3g} | {median / base:.2f} | {temp:.1f} |", flush=True)
    from legjax.config import Config

    print(f"checkpoint segment at T = 30 s: {default_checkpoint(Config(args.scheme, T=30.0))} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
