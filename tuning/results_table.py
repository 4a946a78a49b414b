"""Print the markdown tables of docs/tuning.md from experiments/tuning/*/ (heldout.csv,
heldout_conditions.csv, gains.json).

    python tuning/results_table.py
"""

import csv
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "experiments" / "tuning"
RUNS = ("smc", "ladrc", "sp", "sp_cvar", "sp_ideal_force", "sp_paper_structure", "ladrc4", "rhmpc")


def _num(text: str, spec: str = ".4g") -> str:
    return "—" if text in ("", None) else format(float(text), spec)


def main():
    runs = [r for r in RUNS if (ROOT / r / "gains.json").is_file()]
    print("| run | condition | n | tuned ISE θ1 mean | p95 | ISE f | saturated % | diverged | Table 2 ISE θ1 | Table 2 diverged |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in runs:
        for r in csv.DictReader((ROOT / run / "heldout_conditions.csv").open()):
            print(f"| `{run}` | {r['condition']} | {r['n']} | {_num(r['tuned_ise_theta1_mean'])} | {_num(r['tuned_ise_theta1_p95'])} | "
                  f"{_num(r['tuned_ise_f_mean'])} | {_num(r['tuned_saturated_pct'], '.3f')} | {r['tuned_diverged']} | "
                  f"{_num(r['table2_ise_theta1_mean'])} | {r['table2_diverged']} |")  # fmt: skip
    print()
    print("| run | command | tuned gains | steps | wall time (s) |")
    print("|---|---|---|---|---|")
    for run in runs:
        g = json.loads((ROOT / run / "gains.json").read_text())
        text = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = [{', '.join(f'{x:.4g}' for x in v)}]"
                         for k, v in g["gains"].items())  # fmt: skip
        command = g["command"].replace(f" --out experiments/tuning/{run} --force", "")
        print(f"| `{run}` | `{command}` | {text} | {g['steps_run']} | {g['elapsed_s']:.0f} |")


if __name__ == "__main__":
    main()
