"""`python -m legjax.margins`: gain, phase and delay margins, peak sensitivity and the true delays
with a stable loop, of a scheme's closed loop linearised about an equilibrium (`legjax.linear`).

Example: python -m legjax.margins --scheme sp --gains experiments/tuning/sp_realistic/gains.json --json m.json --plot m.png

The loop is broken where the controller measures: at the outer measurement (after the sensor's
delay line) for the LADRC schemes, at the θ1 encoder for mpc and smc (--break-at chooses). A
tuner's gains file brings the structure it was tuned with and, where it records them, its run's
predictor and force sensor (--predictor and --force-sensor override them).
"""

import math
import sys
from pathlib import Path

from legjax._cli import (
    ArgumentParser,
    UsageError,
    add_cache_argument,
    add_force_reference_argument,
    add_command_scaling_argument,
    add_force_decoupling_argument,
    add_force_samples_argument,
    add_force_sensor_arguments,
    add_saturation_argument,
    announce_float64,
    apply_recorded_run_options,
    fail,
    start_jax,
)
from legjax.checks import InputError

PROG = "python -m legjax.margins"
BREAKS = ("measurement", "command", "encoder")


def _parser() -> ArgumentParser:
    from legjax.config import FORCE_LAWS
    from legjax.controllers.smith_predictor import PREDICTORS
    from legjax.gains import SCHEMES

    p = ArgumentParser(prog=PROG, description="Classical margins of a scheme's linearised closed loop, its delays exact.")
    p.add_argument("--scheme", required=True, choices=tuple(s for s in SCHEMES if s != "rhmpc"), help="control scheme (see README)")
    p.add_argument("--gains", default=None, help="JSON gains file (a tuner's gains.json brings its structure; default Table 2)")
    p.add_argument("--operating-point", type=float, default=None, metavar="THETA1",
                   help="θ1 (rad) of the equilibrium, held by a constant reference (default 0.5, the reference's centre)")
    p.add_argument("--force", type=float, default=None, help="the constant force reference f_d (N) at the equilibrium (default 0)")
    p.add_argument("--break-at", default=None, choices=BREAKS,
                   help="where the loop is broken: the outer measurement (default for ladrc, ladrc4, sp), the LADRC's command θ1d* "
                        "to the SMC, or the θ1 encoder (the default for mpc and smc)")
    p.add_argument("--delay", type=float, default=None, help="the true sensor delay D^s in s (default 2 for ladrc4/sp, else 0)")
    p.add_argument("--predictor-delay", type=float, default=None, help="sp: the Smith predictor's D' in s (default: --delay)")
    p.add_argument("--predictor", default=None, choices=PREDICTORS, help="sp's predictor (default the gains file's run's, else oracle)")
    add_saturation_argument(p)
    add_force_sensor_arguments(p, default=None, default_text="the gains file's run's, else ideal")
    p.add_argument("--force-law", default=None, choices=FORCE_LAWS, help="SMC force law (default the gains file's)")
    add_force_reference_argument(p, "the gains file's, else direct")
    add_force_samples_argument(p, "the gains file's, else all")
    add_command_scaling_argument(p, "the gains file's, else off")
    add_force_decoupling_argument(p, "the gains file's, else off")
    p.add_argument("--smith-filter", default=None, choices=("on", "off"), help="sp: the filtered Smith predictor (default the gains file's)")
    p.add_argument("--order", type=int, default=None, help="LADRC order N (default the gains file's, else Table 2's)")
    p.add_argument("--json", default=None, help="write the margins to this .json")
    p.add_argument("--plot", default=None, help="write Bode and Nyquist plots (.png, .pdf or .svg)")
    add_cache_argument(p)
    return p


def _configure(args):
    from legjax.run import configure

    apply_recorded_run_options(args)  # the gains file's predictor and force sensor, unless given
    fields = {}
    if args.force_sensor is not None:
        fields["force_sensor"] = args.force_sensor
    for name in ("force_law", "force_reference", "force_samples", "order"):
        if getattr(args, name) is not None:
            fields[name] = getattr(args, name)
    if args.smith_filter is not None:
        fields["smith_filter"] = args.smith_filter == "on"
    if args.command_scaling is not None:
        fields["command_scaling"] = args.command_scaling == "on"
    if args.force_decoupling is not None:
        fields["force_decoupling"] = args.force_decoupling == "on"
    # The horizon only bounds the delays configure accepts: the linear model has none.
    longest = max([d for d in (args.delay, args.predictor_delay) if d is not None and math.isfinite(d)], default=0.0)
    return configure(args.scheme, disturbance="none", T=max(30.0, math.ceil(longest) + 1.0), delay=args.delay,
                     predictor_delay=args.predictor_delay, saturation=args.saturation, predictor=args.predictor, gains=args.gains,
                     force_bandwidth=args.force_bandwidth, **fields)  # fmt: skip


def report(lin, m, config) -> dict:
    """The margins as JSON-able data, with what they were computed for."""
    from legjax.io import json_safe

    delays = {c: float(d) for c, d in zip(lin.channels, lin.delays) if c not in ("command", "encoder")}
    body = {
        "scheme": config.scheme,
        "operating_point": {"theta1": lin.theta1, "f": lin.force},
        "break_at": m.break_at,
        "delays": delays,
        "stable": m.stable,
        "unstable_roots": m.unstable_roots,
        "gm": m.gm, "gm_db": m.gm_db, "wpc": m.wpc,
        "pm_deg": m.pm, "wgc": m.wgc,
        "ms": m.ms, "wms": m.wms,
        "delay_margin": m.delay_margin,
        "delay_interval": list(m.delay_interval) if m.delay_interval is not None else None,
        "gain_crossovers": list(m.gain_crossovers),
        "states": list(lin.states),
        "structure": {"order": config.order, "predictor": config.predictor, "force_sensor": config.force_sensor,
                      "force_law": config.force_law, "force_reference": config.force_reference, "force_samples": config.force_samples, "command_scaling": config.command_scaling, "force_decoupling": config.force_decoupling, "smith_filter": config.smith_filter, "saturation": config.saturation},
    }  # fmt: skip
    return json_safe(body)


def summary_lines(body: dict) -> list[str]:
    def f(x, spec=".4g"):  # JSON's None is an infinite margin, or a frequency that does not exist
        return "inf" if x is None else format(x, spec)

    def at(w):
        return "" if w is None else f" at {format(w, '.4g')} rad/s"

    symbols = {"measurement": "D", "predictor": "D'", "control": "D^c"}
    delays = ", ".join(f"{symbols[c]} = {d:g} s" for c, d in body["delays"].items())
    head = f"{body['scheme']} at θ1 = {body['operating_point']['theta1']:g} rad, f_d = {body['operating_point']['f']:g} N"
    lines = [f"{head}, loop broken at the {body['break_at']}" + (f" ({delays})" if delays else "")]
    if not body["stable"]:
        lines.append(f"  closed loop: UNSTABLE ({body['unstable_roots']} roots on or outside the unit circle); the margins below are of an unstable loop")
    else:
        lines.append("  closed loop: stable")
    lines.append(f"  gain margin    {f(body['gm'])} ({f(body['gm_db'], '.2f')} dB){at(body['wpc'])}")
    lines.append(f"  phase margin   {f(body['pm_deg'], '.2f')}°{at(body['wgc'])}")
    lines.append(f"  M_s            {f(body['ms'])}{at(body['wms'])}")
    lines.append(f"  delay margin   {f(body['delay_margin'])} s (PM/ω_gc)")
    if body["delay_interval"] is not None:
        lo, hi = body["delay_interval"]
        lines.append(f"  stable for true delays in [{f(lo)}, {f(hi)}] s, the rest held")
    return lines


def plot_margins(path, lin, m, title: str) -> None:
    """Bode plot of L (magnitude, phase) and its Nyquist curve near −1, written atomically."""
    import numpy as np
    from matplotlib.figure import Figure

    from legjax.io import atomic_path
    from legjax.linear import loop_response

    omega = np.geomspace(1e-3, math.pi / lin.dt * 0.999, 4000)
    L = loop_response(lin, omega, m.break_at)
    slow = np.geomspace(1e-3, min(50.0, math.pi / lin.dt * 0.999), 20000)  # where the phase can be unwrapped
    delayed = m.break_at not in ("command", "encoder")
    without = loop_response(lin, slow, m.break_at, {m.break_at: 0.0} if delayed else None)
    fig = Figure(figsize=(11, 6), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=(1.4, 1))
    ax_mag, ax_ph, ax_ny = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[1, 0]), fig.add_subplot(grid[:, 1])
    ax_mag.loglog(omega, np.abs(L), "C0")
    ax_mag.axhline(1.0, color="k", lw=0.8, ls="--")
    ax_mag.set_ylabel("|L|")
    ax_ph.semilogx(slow, np.unwrap(np.angle(without)) * 180 / math.pi, "C0")
    ax_ph.set_ylabel("∠L + ωD (deg)" if delayed else "∠L (deg)")
    if delayed:
        ax_ph.set_title(f"phase without the broken channel's delay (D = {m.delay:g} s adds −ωD)", fontsize=8)
    ax_ph.set_xlabel("ω (rad/s)")
    for ax in (ax_mag, ax_ph):
        if math.isfinite(m.wgc):
            ax.axvline(m.wgc, color="C2", lw=0.8, label=f"ω_gc, PM {m.pm:.1f}°")
        if math.isfinite(m.wpc):
            ax.axvline(m.wpc, color="C3", lw=0.8, label=f"ω_pc, GM {m.gm:.3g}")
        ax.grid(True, which="both", alpha=0.3)
    ax_mag.legend(loc="lower left", fontsize=8)
    dense = np.concatenate([np.geomspace(1e-4, 1.0, 2000), np.linspace(1.0, min(200.0, math.pi / lin.dt * 0.999), 40000)])
    Ld = loop_response(lin, dense, m.break_at)
    near = np.abs(Ld) < 4.0
    ax_ny.plot(np.where(near, Ld.real, np.nan), np.where(near, Ld.imag, np.nan), "C0", lw=0.8)
    ax_ny.plot([-1], [0], "r+", ms=12, mew=2)
    circle = np.exp(1j * np.linspace(0, 2 * math.pi, 400))
    ax_ny.plot(-1 + m.sm * circle.real, m.sm * circle.imag, "r:", lw=0.8, label=f"M_s = {m.ms:.3g}")
    ax_ny.set_xlim(-3, 2)
    ax_ny.set_ylim(-2.5, 2.5)
    ax_ny.set_aspect("equal")
    ax_ny.set_xlabel("Re L")
    ax_ny.set_ylabel("Im L")
    ax_ny.set_title("Nyquist (|L| < 4)", fontsize=9)
    ax_ny.legend(loc="upper left", fontsize=8)
    ax_ny.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=Path(path).suffix.lstrip("."), dpi=110)


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except UsageError as err:
        return fail(PROG, str(err))
    try:
        from legjax.io import check_output_path

        out = check_output_path(args.json, (".json",), "--json") if args.json else None
        plot = check_output_path(args.plot, (".png", ".pdf", ".svg"), "--plot") if args.plot else None
        start_jax(cache=not args.no_cache)
        from legjax import linear

        config, params = _configure(args)
        if args.break_at in ("measurement", "command") and config.scheme not in ("ladrc", "ladrc4", "sp"):
            raise InputError(f"--break-at {args.break_at}: scheme {config.scheme!r} has no outer loop (it feeds back the encoders); "
                             "use --break-at encoder")  # fmt: skip
        linear.operating_point(config, params, args.operating_point, args.force)  # checks the operating point
    except InputError as err:
        return fail(PROG, str(err))
    announce_float64()
    try:
        lin = linear.linearize(config, params, args.operating_point, args.force)
    except linear.NoEquilibrium as err:  # not bad input: the loop does not come to rest at this operating point
        print(f"{PROG}: {err}", file=sys.stderr)
        return 1
    try:
        m = linear.margins(lin, args.break_at)
    except RuntimeError as err:  # the root count's grid could not follow the characteristic function
        print(f"{PROG}: {err}", file=sys.stderr)
        return 1
    body = report(lin, m, config)
    body["command"] = " ".join(["python -m legjax.margins", *(sys.argv[1:] if argv is None else argv)])
    for line in summary_lines(body):
        print(line)
    if out is not None:
        from legjax.io import write_json

        write_json(out, body)
    if plot is not None:
        from legjax.gains import PAPER_NAMES

        plot_margins(plot, lin, m, f"{PAPER_NAMES[config.scheme]}: loop broken at the {m.break_at}, θ1 = {lin.theta1:g} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
