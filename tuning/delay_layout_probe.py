"""The tuning gradient's cost under the two delay-line layouts (docs/performance.md, "The delay
line under per-rollout delays"): the default sp tuner's objective at one stage, compiled, then the
median of 3 evaluations of the gradient and of the loss.

    python tuning/delay_layout_probe.py [--stage 0|1]

Rows: the realistic batch (each rollout its own true delay) with the per-rollout layout
(`Config.sensor_delay_varies=True`, the default for that family) and with the shared one; and
the batch's keys with the nominal scenario (one shared delay) under both layouts.
"""

import argparse
import dataclasses


def _median_time(fn, *args, repeats=3):
    """Median seconds of fn(*args) after a first call that compiles (legjax.bench's timer)."""
    import jax

    from legjax.profiling import median_time

    jax.block_until_ready(fn(*args))
    return median_time(lambda: fn(*args), repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", type=int, default=0, choices=(0, 1), help="0: T = 10 s, 1: T = 30 s")
    args = parser.parse_args()
    from legjax._cli import start_jax

    start_jax(cache=False)
    import jax.numpy as jnp

    from legjax.tuning import TuneOptions, Tuner

    tuner = Tuner(TuneOptions.recommended("sp"))
    objective = tuner.objective(args.stage)._replace(mode="forward")  # the layouts were measured in forward mode
    phi = jnp.asarray(tuner.space.encode(tuner.params.gains))
    print(f"T = {tuner.horizon(args.stage):g} s, {objective.keys.keys.shape[0]} rollouts, {phi.shape[0]} leaves")
    for batch in ("per-rollout delays", "one shared delay"):
        base = objective if batch == "per-rollout delays" else objective._replace(keys=objective.keys.keys)
        for varies in (True, False):
            probe = base._replace(config=dataclasses.replace(base.config, sensor_delay_varies=varies))
            grad = _median_time(probe, phi)
            loss = _median_time(probe.losses, phi[None])
            print(f"{batch:20s} sensor_delay_varies={varies!s:5s}  gradient {grad:.3f} s  loss {loss:.3f} s  ({grad / loss:.1f}x)", flush=True)


if __name__ == "__main__":
    main()
