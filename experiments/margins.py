"""Margins of every committed controller, and the predicted delay boundary against the simulator.

    python -m experiments.margins [--out experiments/margins] [--skip-boundary]

1. `python -m legjax.margins` for Table 2 and each tuned controller under experiments/tuning/
   (sp_realistic/smc is smc_realistic's gains; the commands are in each JSON's "command"): <name>.json and <name>.png, and margins.md, the
   table docs/tuning.md quotes.
2. boundary.json: for sp (Table 2) and ladrc4 (Table 2 at D = 0.5 s, stable there) and the tuned
   sp in the realistic world, the upper end of the linear model's delay interval against the
   true delay at which the nonlinear simulator's loop, kicked from the equilibrium, stops
   decaying (`legjax.linear.simulated_delay_boundary`, bisection to 0.2 %).
3. delay_error/: the realistic tuned sp on 256 `realistic` scenarios with the true delay held at
   0.8, 1.0 and 1.2 × the predictor's 2 s (`python -m legjax.mc`, each summary.json holds its
   command), and delay_error.md, their ISE θ1 side by side.
"""

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TUNING = ROOT / "experiments" / "tuning"

# (name, arguments of python -m legjax.margins)
CONTROLLERS = (
    ("mpc_table2", ["--scheme", "mpc"]),
    ("smc_table2", ["--scheme", "smc"]),
    ("smc_tuned", ["--scheme", "smc", "--gains", "experiments/tuning/smc/gains.json"]),
    ("smc_realistic", ["--scheme", "smc", "--gains", "experiments/tuning/smc_realistic/gains.json"]),
    ("ladrc_table2", ["--scheme", "ladrc"]),
    ("ladrc_tuned", ["--scheme", "ladrc", "--gains", "experiments/tuning/ladrc/gains.json"]),
    ("ladrc4_table2", ["--scheme", "ladrc4"]),
    ("ladrc4_table2_D0.5", ["--scheme", "ladrc4", "--delay", "0.5"]),
    ("ladrc4_tuned", ["--scheme", "ladrc4", "--gains", "experiments/tuning/ladrc4/gains.json"]),
    ("sp_table2", ["--scheme", "sp"]),
    ("sp_tuned_paper", ["--scheme", "sp", "--gains", "experiments/tuning/sp/gains.json"]),
    ("sp_cvar", ["--scheme", "sp", "--gains", "experiments/tuning/sp_cvar/gains.json"]),
    ("sp_ideal_force", ["--scheme", "sp", "--gains", "experiments/tuning/sp_ideal_force/gains.json"]),
    ("sp_paper_structure", ["--scheme", "sp", "--gains", "experiments/tuning/sp_paper_structure/gains.json"]),
    ("sp_realistic", ["--scheme", "sp", "--gains", "experiments/tuning/sp_realistic/gains.json"]),
)
# (name, scheme, gains, configure options, horizon T of the simulations)
BOUNDARY_CASES = (
    ("sp_table2", "sp", None, {}, 200.0),
    ("ladrc4_table2_D0.5", "ladrc4", None, {"delay": 0.5}, 200.0),
    ("sp_realistic", "sp", "experiments/tuning/sp_realistic/gains.json", {"predictor": "model", "force_sensor": "lowpass"}, 900.0),
    ("sp_tuned_paper", "sp", "experiments/tuning/sp/gains.json", {"predictor": "model", "force_sensor": "lowpass"}, 200.0),
)


def margins_table(rows: list[tuple[str, dict]]) -> str:
    def f(x, spec=".3g"):
        return "∞" if x is None else format(x, spec)

    lines = ["| controller | stable | GM (dB) | PM (°) at ω_gc (rad/s) | M_s | delay margin (s) | stable true delays (s) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, m in rows:
        interval = "—" if m["delay_interval"] is None else f"[{f(m['delay_interval'][0])}, {f(m['delay_interval'][1])}]"
        margin = f(m["delay_margin"]) if m["stable"] else "—"  # an unstable loop has no delay margin
        lines.append(f"| {name} | {'yes' if m['stable'] else 'no (' + str(m['unstable_roots']) + ' roots)'} | {f(m['gm_db'], '.1f')} | "
                     f"{f(m['pm_deg'], '.1f')} at {f(m['wgc'])} | {f(m['ms'])} | {margin} | {interval} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.margins")
    parser.add_argument("--out", default="experiments/margins", help="output directory (run from the repository root)")
    parser.add_argument("--skip-boundary", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from legjax import margins as cli

    rows = []
    for name, command in CONTROLLERS:
        code = cli.main([*command, "--json", str(out / f"{name}.json"), "--plot", str(out / f"{name}.png")])
        if code != 0:
            print(f"{name}: python -m legjax.margins exited {code}", file=sys.stderr)
            return code
        rows.append((name, json.loads((out / f"{name}.json").read_text())))
    from legjax.io import write_text

    write_text(out / "margins.md", "Made by `python -m experiments.margins`; each row's command is in its JSON.\n\n" + margins_table(rows))
    if args.skip_boundary:
        return 0

    from legjax import linear
    from legjax.io import write_json
    from legjax.run import configure

    cases = []
    for name, scheme, gains, options, T in BOUNDARY_CASES:
        config, params = configure(scheme, disturbance="none", gains=gains, **options)
        lin = linear.linearize(config, params)
        m = linear.margins(lin)
        lo, hi = m.delay_interval
        ends = [("upper", hi)] + ([("lower", lo)] if lo > 0 else [])
        for end, predicted in ends:
            start = time.perf_counter()
            # A bracket of ±10 % that stays on this side of the nominal delay (the other end may be near).
            width = min(0.1 * predicted, 0.5 * abs(predicted - m.delay))
            simulated = linear.simulated_delay_boundary(config, params, lin, predicted - width, predicted + width, T=T)
            cases.append({"controller": name, "end": end, "predicted": predicted, "simulated": simulated,
                          "relative_difference": simulated / predicted - 1.0, "horizon_s": T, "kick_Nm": [1.0, 0.0],
                          "seconds": time.perf_counter() - start})  # fmt: skip
            print(f"{name} ({end} end): predicted {predicted:.4g} s, simulated {simulated:.4g} s ({100 * (simulated / predicted - 1):+.2f} %)")
    write_json(out / "boundary.json", {"command": "python -m experiments.margins", "cases": cases})
    return delay_error(out / "delay_error")


DELAY_FACTORS = (0.8, 1.0, 1.2)


def delay_error(out: Path) -> int:
    """The realistic tuned sp under a true delay of 0.8, 1.0 and 1.2 × D' (module docstring, 3)."""
    from legjax import mc
    from legjax.io import write_text

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for factor in DELAY_FACTORS:
        study = out / f"delay_factor_{factor}"
        code = mc.main(["--scheme", "sp", "--gains", "experiments/tuning/sp_realistic/gains.json", "--predictor", "model",
                        "--scenario", "realistic", "--knob", f"delay_factor={factor}", "--n", "256", "--seed", "7",
                        "--out", str(study), "--force", "--quiet"])  # fmt: skip
        if code != 0:
            return code
        for path in study.iterdir():  # the summary is what the table needs; the samples are 150 kB a study
            if path.name not in ("summary.json", "study.json"):
                path.unlink()
        summary = json.loads((study / "summary.json").read_text())
        rows.append((factor, {r["metric"]: r for r in summary["headline"]}))
    nominal = dict(rows)[1.0]
    lines = ["Made by `python -m experiments.margins`: the realistic tuned sp (D' = 2 s) on 256 `realistic` scenarios (mc seed 7) with the",
             "true delay held at D'·factor; ISE θ1 in rad²·s, the ratio to factor 1.0 in brackets.", "",
             "| true delay | diverged | whole-run p50 | p95 | max | settled (t ≥ 10 s) p50 | p95 | max |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for factor, m in rows:
        cells = []
        for metric in ("ise_theta1", "ise_theta1_settled"):
            for stat in ("p50", "p95", "max"):
                cells.append(f"{m[metric][stat]:.4g} ({m[metric][stat] / nominal[metric][stat]:.2f}×)")
        lines.append(f"| {2.0 * factor:.1f} s | {m['ise_theta1']['divergence_rate']:.0%} | " + " | ".join(cells) + " |")
    write_text(out / "delay_error.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    from legjax._cli import start_jax

    start_jax()
    sys.exit(main())
