"""`python -m legjax.simulate`: one rollout of a scheme; metrics as JSON on stdout.

Example: python -m legjax.simulate --scheme sp --disturbance uniform --seed 0 --out sp.npz --plot sp.png

With --scenario (MODEL.md §9) the rollout's knobs are drawn from PRNGKey(--seed), the key that
also draws its disturbance; the JSON then says which ("scenario": its family and knobs) and has
the settled metrics (t ≥ min(10 s, T/2), suffix _settled).
"""

import json
import sys

from legjax._cli import (
    ArgumentParser,
    UsageError,
    add_cache_argument,
    add_force_sensor_arguments,
    add_rhmpc_arguments,
    add_saturation_argument,
    add_scenario_arguments,
    announce_float64,
    apply_recorded_run_options,
    fail,
    rhmpc_options,
    scenario_options,
    start_jax,
)
from legjax.checks import InputError

PROG = "python -m legjax.simulate"


def _parser() -> ArgumentParser:
    from legjax.controllers.smith_predictor import PREDICTORS
    from legjax.disturbance import DISTURBANCES
    from legjax.gains import SCHEMES

    p = ArgumentParser(prog=PROG, description="Simulate the constrained two-link leg under one control scheme.")
    p.add_argument("--scheme", required=True, choices=SCHEMES, help="control scheme (see README)")
    p.add_argument("--disturbance", default="uniform", choices=DISTURBANCES, help="disturbance torque (default uniform)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the uniform disturbance and the scenario's draw (default 0)")
    p.add_argument("--T", type=float, default=30.0, help="horizon in s (default 30)")
    p.add_argument("--dt", type=float, default=0.001, help="step in s (default 0.001)")
    p.add_argument("--delay", type=float, default=None, help="sensor delay D^s in s (default 2 for ladrc4/sp, else 0)")
    p.add_argument("--predictor-delay", type=float, default=None,
                   help="sp: the Smith predictor's delay D' in s when it differs from the true --delay (default: --delay)")
    p.add_argument("--control-delay", type=float, default=0.0, help="control delay D^c in s between LADRC and SMC (default 0)")
    add_saturation_argument(p)
    p.add_argument("--predictor", default=None, choices=PREDICTORS, help="Smith predictor for sp (default the --gains file's run's, else oracle)")
    p.add_argument("--leso", default="zoh", choices=("zoh", "euler"), help="LESO discretisation (default zoh)")
    p.add_argument("--gains", default=None, help="JSON gains file (every gain of the scheme)")
    add_force_sensor_arguments(p, default=None, default_text="the scenario's, else ideal")
    add_scenario_arguments(p)
    add_rhmpc_arguments(p)
    p.add_argument("--out", default=None, help="write the trajectory to this .npz")
    p.add_argument("--plot", default=None, help="write a figure (.png, .pdf or .svg)")
    add_cache_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except UsageError as err:
        return fail(PROG, str(err))
    try:
        from legjax.io import check_output_path

        out = check_output_path(args.out, (".npz",), "--out") if args.out else None
        plot = check_output_path(args.plot, (".png", ".pdf", ".svg"), "--plot") if args.plot else None
        apply_recorded_run_options(args)
        fam, fields = scenario_options(args)
        if args.force_sensor is not None:
            fields["force_sensor"] = args.force_sensor
        start_jax(cache=not args.no_cache)
        import jax

        from legjax.run import _seed, configure, scenario_params
        from legjax.scenarios import settle_time

        _seed(args.seed)
        config, params = configure(
            args.scheme, disturbance=args.disturbance, T=args.T, dt=args.dt, delay=args.delay, predictor_delay=args.predictor_delay,
            control_delay=args.control_delay, saturation=args.saturation, predictor=args.predictor,
            gains=args.gains, leso=args.leso, force_bandwidth=args.force_bandwidth, scenario=fam,
            **fields, **rhmpc_options(args),
        )  # fmt: skip
        key = jax.random.PRNGKey(args.seed)
        knobs = None
        if fam is not None:
            params, knobs = scenario_params(params, fam, key)
        from legjax.validation import validate

        validate(config, params)
    except InputError as err:
        return fail(PROG, str(err))
    announce_float64()

    from legjax.gains import PAPER_NAMES
    from legjax.io import save_trajectory
    from legjax.metrics import compute_metrics, metrics_to_json
    from legjax.rollout import rollout

    traj = rollout(config, params, key)
    metrics = metrics_to_json(compute_metrics(traj, config.dt, None if fam is None else settle_time(config.T)))
    if out is not None:
        save_trajectory(out, traj, metrics)
    if plot is not None:
        from legjax.plot import plot_trajectory

        limit = float(params.torque_limit) if config.saturation else None
        title = f"{PAPER_NAMES[config.scheme]} — {config.disturbance} disturbance, seed {args.seed}"
        if fam is not None:
            title += f", {fam.name} scenario"
        plot_trajectory(plot, traj, title, limit)
    head = {"scheme": config.scheme, "disturbance": config.disturbance, "seed": args.seed}
    if fam is not None:
        from legjax.scenarios import knobs_to_json

        head["scenario"] = {"family": fam.name, "knobs": knobs_to_json(knobs)}
    print(json.dumps({**head, **metrics}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
