"""What the outer feedback can earn in the realistic family (issue 24's ablation): the tuned sp with
its delayed feedback on and cut, with the family's knobs set to nominal one at a time.

    python -m experiments.feedback_share [--gains experiments/tuning/sp_realistic/gains.json]
                                         [--out experiments/tuning/sp_realistic/feedback_share] [--n 256]

With the feedback cut, the LESO sees the model predictor's ŷ alone (`--outer-feedback cut`). Where
the true leg is the nominal model (plant factors 1, true delay D', no encoder bias, no load step,
no noise), the Smith correction y(t − D) − ŷ(t − D') vanishes once the start has passed, and the
two loops are one: their settled error is the same floor, the inner loop's tracking of the drawn
reference under the drawn disturbance. The feedback can only remove what the other knobs add
above that floor, so cut / floor caps the ablation's ratio for these gains (up to the sampling
noise of the medians), whatever the outer loop does with its measurement. Every study is `python -m legjax.mc` on `--scenario realistic`
(seed 7, the model predictor and the family's 200 rad/s force sensor, as the tuner evaluates);
OUT/<row>_<on|cut>/ holds each, and a study whose study.json holds the command it would run and
the gains the file holds now is reused. OUT/feedback_share.json and .md hold the table docs/tuning.md quotes.
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

NOMINAL = {"encoder_bias": "encoder_bias=0", "load": "load=0", "plant": "plant_factors=1", "delay": "delay_factor=1", "noise": "noise=off"}
ROWS = {  # row → the knobs set to nominal
    "as drawn": [],
    "no encoder bias": ["encoder_bias"],
    "no load step": ["load"],
    "nominal plant": ["plant"],
    "true delay = D'": ["delay"],
    "no sensor noise": ["noise"],
    "all five nominal (the floor)": list(NOMINAL),
}
METRIC = "ise_theta1_settled"


def _slug(row: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in row.split(" (")[0]).strip("_")


def _reusable(record: Path, command: str, gains: dict) -> bool:
    """Whether a saved study is this one: the same command and the gains file's present values (the
    command names the file, not what it holds)."""
    if not record.is_file():
        return False
    saved = json.loads(record.read_text())
    return saved.get("command") == command and saved.get("options", {}).get("gains") == gains


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.feedback_share")
    parser.add_argument("--gains", default="experiments/tuning/sp_realistic/gains.json")
    parser.add_argument("--out", default="experiments/tuning/sp_realistic/feedback_share")
    parser.add_argument("--n", type=int, default=256)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from legjax import mc
    from legjax.io import load_gains_file, write_json, write_text

    gains = load_gains_file(args.gains, "sp")  # the values `mc` records in each study.json
    table = []
    for row, nominal in ROWS.items():
        entry = {"row": row, "nominal": [NOMINAL[k] for k in nominal]}
        for feedback in ("on", "cut"):
            study = out / f"{_slug(row)}_{feedback}"
            argv = ["--scheme", "sp", "--gains", args.gains, "--predictor", "model", "--scenario", "realistic",
                    *[a for k in nominal for a in ("--knob", NOMINAL[k])], "--outer-feedback", feedback,
                    "--n", str(args.n), "--seed", "7", "--out", str(study), "--force", "--quiet"]  # fmt: skip
            command = " ".join(["python -m legjax.mc", *argv])
            record = study / "study.json"
            if not _reusable(record, command, gains):
                code = mc.main(argv)
                if code != 0:
                    return code
                for path in study.iterdir():  # the record and the summary are what is committed
                    if path.name not in ("study.json", "summary.json"):
                        shutil.rmtree(path) if path.is_dir() else path.unlink()
            summary = {r["metric"]: r for r in json.loads((study / "summary.json").read_text())["summary"]}
            s = summary[METRIC]
            entry[feedback] = {"p50": s["p50"], "p95": s["p95"], "max": s["max"], "divergence_rate": s["divergence_rate"],
                               "command": command}  # fmt: skip
        entry["cut_over_on"] = entry["cut"]["p50"] / entry["on"]["p50"]
        table.append(entry)
    floor = table[-1]["on"]["p50"]
    bound = table[0]["cut"]["p50"] / floor
    result = {"gains": args.gains, "n": args.n, "metric": METRIC, "rows": table, "floor_p50": floor,
              "cap_cut_over_floor": bound, "measured_cut_over_on": table[0]["cut_over_on"]}  # fmt: skip
    write_json(out / "feedback_share.json", result)
    lines = [f"# The outer feedback's share: settled ISE θ1 (t ≥ 10 s, rad²·s), {args.n} realistic scenarios (mc seed 7)", "",
             f"Gains: `{args.gains}`. Written by `python -m experiments.feedback_share`.", "",
             "| knobs set to nominal | feedback on p50 | p95 | max | cut p50 | p95 | max | cut / on (p50) |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in table:
        on, cut = e["on"], e["cut"]
        lines.append(f"| {e['row']} | {on['p50']:.4f} | {on['p95']:.4f} | {on['max']:.4f} | {cut['p50']:.4f} | {cut['p95']:.4f} "
                     f"| {cut['max']:.4f} | {e['cut_over_on']:.2f} |")  # fmt: skip
    under = [f"the {e['row']} row's {fb} median by {floor - e[fb]['p50']:.4f}" for e in table[:-1] for fb in ("on", "cut")
             if e[fb]["p50"] < floor]  # fmt: skip
    below = f", as {', '.join(under)} does" if under else " (none of these rows' medians does)"
    verdict = (
        "With every knob but the start, the reference and the disturbance at nominal, the delayed measurement holds "
        "nothing the model predictor does not know (y(t − D) = ŷ(t − D') once the start has passed): on and cut are the "
        f"same loop (cut / on {table[-1]['cut_over_on']:.2f}) and their settled error is this controller's floor, {floor:.4f} "
        "at the median. The outer feedback can only remove what the knobs add above it: with these gains the cut as drawn, "
        f"{table[0]['cut']['p50']:.4f}, over the floor caps the ablation's ratio at the median near {bound:.2f} (measured: "
        f"{table[0]['cut_over_on']:.2f}). An estimate, not a bound: a perturbed draw can fall below the floor by chance"
        f"{below}. A ratio of 5 needs a floor (the tracking of the drawn reference) at most a quarter of what the knobs add "
        "to the cut."
    )
    lines += ["", verdict, ""]
    write_text(out / "feedback_share.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
