"""What the tuner's robustness term changes (issue 26): the paper-scenario sp tuned with and without it.

    python -m experiments.robust [--out experiments/tuning/sp_robust]

1. Tuning runs with the options of experiments/tuning/sp (the paper scenario, the model
   predictor at D' = 2 s, the 200 rad/s force sensor, training plants within ±20 %): OUT/plain/,
   as it was, and with the robustness term: OUT/interval/ with `--delay-interval 1.6:2.4` (M_s ≤ 2
   for every true delay from 0.8 to 1.2 × D', the interval of issue 26) and OUT/wide/ with
   `--delay-interval 1.2:2.8` (0.6 to 1.4 × D'), both searching from Table 2 as the plain run
   does, and OUT/retune/, the plain run's result retuned with `--delay-interval 1.6:2.4` (one
   start, the plain gains). Each gains.json holds its command; a run whose gains.json holds the
   command it would run is reused.
2. Their margins (`python -m legjax.margins`): OUT/<name>_margins.json.
3. Each on 64 held-out disturbances and ±20 % plants (mc seed 7) at true delays from 1.2 to 2.8 s,
   the predictor keeping D' = 2 s (`python -m legjax.mc --delay ... --predictor-delay 2`):
   OUT/<name>_delays/summary.json.
4. OUT/robust.md: the table docs/tuning.md quotes.
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

# experiments/tuning/sp's options (its gains.json), spelled out against today's defaults for sp.
PAPER_SP = ["--scheme", "sp", "--scenario", "paper", "--predictor", "model", "--order", "2", "--batch", "8", "--test", "16",
            "--steps", "80", "--short-steps", "40", "--patience", "15", "--weights", "1,1,1", "--mismatch", "0.2",
            "--force-sensor", "lowpass", "--z0-mode", "absolute", "--force-law", "proportional", "--smith-filter", "off",
            "--reference-feedforward", "off", "--inner-first", "off", "--force-reference", "direct", "--command-scaling", "off",
            "--force-decoupling", "off", "--no-conditions", "--quiet"]  # fmt: skip
VARIANTS = {"plain": [], "interval": ["--delay-interval", "1.6:2.4"], "wide": ["--delay-interval", "1.2:2.8"],
            "retune": ["--start", "{out}/plain/gains.json", "--starts", "1", "--delay-interval", "1.6:2.4"]}
TRUE_DELAYS = (1.2, 1.6, 2.0, 2.4, 2.8)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.robust")
    parser.add_argument("--out", default="experiments/tuning/sp_robust", help="output directory (run from the repository root)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from legjax import margins, mc, tune

    rows = {}
    for name, extra in VARIANTS.items():
        run = out / name
        gains = run / "gains.json"
        argv = [*PAPER_SP, *(a.format(out=out) for a in extra), "--out", str(run), "--force"]
        command = " ".join(["python -m legjax.tune", *argv])
        if not (gains.is_file() and json.loads(gains.read_text()).get("command") == command):
            code = tune.main(argv)
            if code != 0:
                return code
            for path in run.glob("checkpoint-*.json"):
                path.unlink()
        code = margins.main(["--scheme", "sp", "--gains", str(gains), "--json", str(out / f"{name}_margins.json")])
        if code != 0:
            return code
        study = out / f"{name}_delays"
        code = mc.main(["--scheme", "sp", "--gains", str(gains), "--predictor", "model", "--force-sensor", "lowpass", "--mismatch", "0.2",
                        "--delay", ",".join(f"{d:g}" for d in TRUE_DELAYS), "--predictor-delay", "2", "--n", "64", "--seed", "7",
                        "--out", str(study), "--force", "--quiet"])  # fmt: skip
        if code != 0:
            return code
        for path in study.iterdir():  # the summary is what the table needs
            if path.name not in ("summary.json", "study.json"):
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        rows[name] = (json.loads(gains.read_text()), json.loads((out / f"{name}_margins.json").read_text()),
                      json.loads((study / "summary.json").read_text()))  # fmt: skip
    from legjax.io import write_text

    write_text(out / "robust.md", table(rows))
    print(table(rows))
    return 0


def table(rows: dict) -> str:
    def f(x, spec=".3g"):
        return "—" if x is None else format(x, spec)

    given = "; ".join(f"{name}: `{' '.join(extra)}`".replace("{out}", "OUT") for name, extra in VARIANTS.items() if extra)
    lines = ["Made by `python -m experiments.robust`: the paper-scenario sp (experiments/tuning/sp's options) tuned without the",
             f"robustness term (plain) and with it ({given}; M_s ≤ 2 at 5 true delays over the interval). Margins of the nominal loop",
             "at D' = 2 s; ISE θ1 (rad²·s) on 64 held-out disturbances and ±20 % plants with the true delay set, the predictor keeping",
             "D' = 2 s: median [p95, max] over the runs that did not diverge, and how many diverged.", "",
             "| run | GM (dB) | PM (°) | M_s | stable true delays (s) | " + " | ".join(f"D = {d:g} s" for d in TRUE_DELAYS) + " |",
             "|---|---|---|---|---|" + "---|" * len(TRUE_DELAYS)]  # fmt: skip
    for name, (gains, m, summary) in rows.items():
        by_delay = {r["delay"]: r for r in summary["summary"] if r["metric"] == "ise_theta1"}
        cells = []
        for d in TRUE_DELAYS:
            r = by_delay[d]
            cells.append(f"{f(r['p50'])} [{f(r['p95'])}, {f(r['max'])}], {r['divergence_rate']:.0%} div.")
        interval = "—" if m["delay_interval"] is None else f"[{f(m['delay_interval'][0])}, {f(m['delay_interval'][1])}]"
        lines.append(f"| {name} | {f(m['gm_db'], '.1f')} | {f(m['pm_deg'], '.1f')} | {f(m['ms'])} | {interval} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    from legjax._cli import start_jax

    start_jax()
    sys.exit(main())
