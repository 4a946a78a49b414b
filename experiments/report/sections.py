"""The report's sections beyond the claims: the paper's table beside legjax's, the Smith predictor, the
stability margins, a fair MPC, the tuned controllers, the architecture's ablation and the bottom line."""

import json
from pathlib import Path

import numpy as np

from experiments.paper import (
    FIGURES,
    LABELS,
    MARGIN_LABELS,
    PAPER_FORCE_PEAKS,
    RATE_MIN_FORCE,
    T_SETTLE,
    TUNED,
)  # fmt: skip
from experiments.report.facts import MISMATCH, initial_error, table2
from experiments.report.formatting import QUANTITY, S_MIN, dist, error_rate, g, margin, nearest_crossing, pct


def paper_table(s: dict, mc: dict) -> list[str]:
    """Every number the paper reports (Figs. 6-16) beside legjax's, same metric and window."""
    rows: dict[tuple[str, str], tuple[list[int], float]] = {}
    for figure in FIGURES:
        for metric, values in figure.paper.items():
            for run, value in zip(figure.runs, values):
                rows.setdefault((run, metric), ([], value))[0].append(figure.number)
    n = next(iter(mc.values()))["diverged"].shape[0] if mc else 0
    out = [
        f"| quantity | run | Fig. | window | the paper | legjax, seed 0 | unmasked | legjax, {n} seeds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (run, metric), (figs, value) in rows.items():
        m = s[run]
        whole = f"[0, {m['t_diverged']:.2f}) s, diverged" if m["diverged"] else "whole run"
        windows = [(f"t ≥ {T_SETTLE:g} s", "_settled"), (whole, "")] if not metric.startswith("ise") else [(whole, "")]
        for window, suffix in windows:
            key = f"{metric}{suffix}"
            if metric == "error_rate_ef":
                seed0 = error_rate(m, suffix)
                unmasked = error_rate(m, suffix + "_unmasked") if f"f_ref_at_peak_ef{suffix}_unmasked" in m else "—"
            else:
                fmt = (lambda v: f"{v:.2f}") if metric == "t_peak_ef" else g
                seed0 = fmt(m[key])
                unmasked = fmt(m[f"{key}_unmasked"]) if f"{key}_unmasked" in m else "—"
            if run not in mc:
                many = "— (deterministic)"
            elif metric == "error_rate_ef":  # over the seeds whose peak is where the rate is comparable
                comparable = np.abs(mc[run][f"f_ref_at_peak_ef{suffix}"]) >= RATE_MIN_FORCE
                many = f"{dist(mc[run][key][comparable])} % ({int(comparable.sum())} seeds comparable)" if comparable.any() else "not comparable"
            else:
                many = dist(mc[run][key])
            out.append(f"| {QUANTITY[metric]} | {LABELS[run]} | {', '.join(map(str, figs))} | {window} | {value:.5g} | {seed0} | {unmasked} | {many} |")
    return out


def predictor_section(mc: dict) -> list[str]:
    rows = [("sp_uniform", "oracle, exact plant"), ("sp_oracle_mismatch", f"oracle, ±{pct(MISMATCH)} mismatch"),
            ("sp_model_mismatch", f"model, ±{pct(MISMATCH)} mismatch")]  # fmt: skip
    out = [
        "| predictor, true plant | diverged | ISE θ1 (rad²·s) | ISE θ1, t ≥ 10 s | ISE f (N²·s) | peak e_f, t ≥ 10 s (N) |",
        "|---|---|---|---|---|---|",
    ]
    for name, label in rows:
        m = mc[name]
        out.append(f"| {label} | {pct(np.mean(m['diverged']))} | {dist(m['ise_theta1'])} | {dist(m['ise_theta1_settled'])} | {dist(m['ise_f'])} | {dist(m['peak_ef_settled'])} |")
    oracle, model = mc["sp_oracle_mismatch"], mc["sp_model_mismatch"]
    ratio = model["ise_theta1_settled"] / oracle["ise_theta1_settled"]
    out += [
        "",
        f"Paired over the same seeds and the same perturbed plants, the model predictor's settled ISE θ1 over the oracle's has "
        f"median {g(np.median(ratio))} [{g(np.percentile(ratio, 5))}, {g(np.percentile(ratio, 95))}]; it is lower in "
        f"{pct(np.mean(ratio < 1))} of the samples. The oracle predicts from the true, undelayed θ1, so a wrong plant "
        f"model cannot hurt it; the model predictor runs a nominal copy of the inner loop, so the mismatch enters its "
        "prediction. " + ("Both keep every sample stable." if not (oracle["diverged"].any() or model["diverged"].any())
                          else f"Diverged: oracle {pct(np.mean(oracle['diverged']))}, model {pct(np.mean(model['diverged']))}."),
    ]
    return out


def margin_section(mc: dict) -> list[str]:
    out = [
        "| scheme | largest delay with no divergence (s) | first delay with ≥ 50 % diverged (s) | median ISE θ1 at 0 s | at 2 s |",
        "|---|---|---|---|---|",
    ]
    for name, label in MARGIN_LABELS.items():
        m = mc[name]
        delays = np.unique(m["delay"])
        rates = np.array([np.mean(m["diverged"][m["delay"] == d]) for d in delays])
        safe, unsafe = margin(m)
        text = "none (diverges at 0 s)" if safe is None else f"{safe:g}" if unsafe is not None else f"≥ {safe:g} (the whole grid)"
        half = delays[rates >= 0.5]
        first_half = f"{half[0]:g}" if half.size else f"none up to {delays[-1]:g}"

        def med(d):
            at = (m["delay"] == d) & ~m["diverged"].astype(bool)
            return g(np.median(m["ise_theta1"][at])) if at.any() else "all diverged"

        out.append(f"| {label} | {text} | {first_half} | {med(0.0)} | {med(2.0)} |")
    n = int(mc["margin_ladrc"]["index"].max()) + 1
    out += [
        "",
        f"Sensor delay D^s on the grid {grid_text(np.unique(mc['margin_ladrc']['delay']))} s, {n} seeds per delay, the predictor's D'^s = D^s. MPC and SMC have no "
        f"entry: they feed back the undelayed joint state (MODEL.md §5), so the sensor delay is not in their loop. "
        f"![delay margin](../experiments/reproduction/montecarlo/delay_margin.png)",
    ]
    return out


def fair_mpc_section(single: dict, mc: dict) -> list[str]:
    """C1 asked of a receding-horizon MPC (docs/model.md, 'rhmpc'), hand-set and tuned."""
    rows = [("SMC", "Table 2", "smc", "smc_uniform"), ("SMC", "tuned", None, "tuned_smc"),
            ("MPC of Eqs. 13-17", "Table 2", "mpc", "mpc_uniform"),
            ("receding-horizon MPC", "hand-set", "rhmpc", "rhmpc_uniform"), ("receding-horizon MPC", "tuned", None, "tuned_rhmpc")]  # fmt: skip
    out = [
        "| controller | gains | ISE θ1, step, seed 0 | t ≥ 10 s | ISE θ1, uniform (MC) | t ≥ 10 s | ISE f (MC) | peak e_f (MC, N) | peak \\|τ\\| (MC, N·m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, label, run, study in rows:
        m = mc[study]
        step = (g(single[f"{run}_step"]["ise_theta1"]), g(single[f"{run}_step"]["ise_theta1_settled"])) if run else ("—", "—")
        tau = np.maximum(m["peak_tau1"], m["peak_tau2"])
        out.append(f"| {name} | {label} | {step[0]} | {step[1]} | {dist(m['ise_theta1'])} | {dist(m['ise_theta1_settled'])} | "
                   f"{dist(m['ise_f'])} | {dist(m['peak_ef'])} | {dist(tau)} |")  # fmt: skip
    pairs = (("smc_uniform", "rhmpc_uniform", "SMC (Table 2) against the hand-set receding-horizon MPC"),
             ("tuned_smc", "tuned_rhmpc", "tuned SMC against tuned receding-horizon MPC"))  # fmt: skip
    said = []
    for a, b, what in pairs:
        frac = float(np.mean(mc[a]["ise_theta1"] < mc[b]["ise_theta1"]))
        frac_settled = float(np.mean(mc[a]["ise_theta1_settled"] < mc[b]["ise_theta1_settled"]))
        said.append(f"{what}: SMC has the lower ISE θ1 in {pct(frac)} of the seeds ({pct(frac_settled)} after t = {T_SETTLE:g} s)")
    ratio = float(np.median(mc["tuned_rhmpc"]["ise_theta1"] / mc["tuned_smc"]["ise_theta1"]))
    tau = {k: float(np.median(np.maximum(mc[k]["peak_tau1"], mc[k]["peak_tau2"]))) for k in ("tuned_smc", "tuned_rhmpc")}
    out += ["", "; ".join(said) + f" (median ratio of the tuned ISEs rhmpc/SMC {g(ratio)}). The budgets differ: the tuned "
            f"SMC commands up to {g(tau['tuned_smc'])} N·m (smc runs without saturation and its tuning only penalises the excess), "
            f"the tuned receding-horizon MPC {g(tau['tuned_rhmpc'])} N·m, its QP's bound. The receding-horizon MPC feeds back no "
            "force, so a disturbance's effect on f is not corrected, where SMC's K_f divides it by 1 + K_f: its median ISE f is "
            f"{g(np.median(mc['tuned_rhmpc']['ise_f']) / np.median(mc['tuned_smc']['ise_f']))}× the tuned SMC's."]  # fmt: skip
    return out


def tuned_section(mc: dict) -> list[str]:
    names = {"smc": "smc_uniform", "ladrc": "ladrc_uniform", "ladrc4": "ladrc4_uniform", "sp": "sp_uniform", "rhmpc": "rhmpc_uniform"}
    out = [
        "| scheme | gains | diverged | ISE θ1 (rad²·s) | ISE θ1, t ≥ 10 s | ISE f (N²·s) | peak e_f (N) | tuned better on ISE θ1 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scheme, base_name in names.items():
        base, tuned = mc[base_name], mc[f"tuned_{scheme}"]
        better = pct(np.mean(tuned["ise_theta1"] < base["ise_theta1"]))
        for label, m, b in (("Table 2" if scheme != "rhmpc" else "hand-set", base, ""), ("tuned", tuned, better)):
            out.append(f"| {scheme} | {label} | {pct(np.mean(m['diverged']))} | {dist(m['ise_theta1'])} | {dist(m['ise_theta1_settled'])} | {dist(m['ise_f'])} | {dist(m['peak_ef'])} | {b} |")
    out += ["", "Tuned gains: " + ", ".join(f"[{s}]({'../' + p})" for s, p in TUNED.items()) + " (made by `bash tuning/run_experiments.sh`, docs/tuning.md); the tuning trained on " + trained_on() + " of its own key stream, not on these."]
    return out


ROOT = Path(__file__).resolve().parent.parent.parent  # the repository


def _worse_or_better(ratio: float) -> str:
    """cut / on as words: '1.35× worse', or for a cut that does better, '1.27× better'."""
    return f"{ratio:.2f}× worse" if ratio >= 1.0 else f"{1.0 / ratio:.2f}× better"


ABLATION = Path(__file__).resolve().parent.parent / "tuning" / "sp_realistic" / "feedback_ablation.json"


def architecture_section() -> list[str]:
    """What the feedback ablation (tuning/feedback_ablation.py) says about the paper's architecture:
    the delayed outer loop on and cut, and the inner SMC alone, in MODEL.md §9's realistic scenarios."""
    if not ABLATION.is_file():
        return ["(No feedback ablation committed: `python tuning/feedback_ablation.py ...`, docs/tuning.md.)"]
    data = json.loads(ABLATION.read_text())
    rows = {(r["scenarios"], r["controller"]): r for r in data["rows"]}
    arms = list(dict.fromkeys(r["scenarios"] for r in data["rows"]))
    controllers = list(dict.fromkeys(r["controller"] for r in data["rows"]))
    out = ["| held-out scenarios | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for arm in arms:
        cells = []
        for c in controllers:
            r = rows[(arm, c)]
            st = r["ise_theta1_settled"]
            cells.append(f"{g(st['p50'])} [{g(st['p95'])}], {r['diverged']}/{r['n']} diverged")
        out.append(f"| {arm} | " + " | ".join(cells) + " |")
    on, cut = rows[("as drawn", "sp, feedback on")], rows[("as drawn", "sp, feedback cut")]
    smc = rows.get(("as drawn", "smc alone"))

    def cut_ratio(arm):  # cut / on, settled p50
        return rows[(arm, "sp, feedback cut")]["ise_theta1_settled"]["p50"] / rows[(arm, "sp, feedback on")]["ise_theta1_settled"]["p50"]

    ratio = cut_ratio("as drawn")
    ratios = {arm: cut_ratio(arm) for arm in arms}
    knob_arms = [arm for arm in ("encoder bias 0", "load 0") if arm in ratios]
    # The knob whose removal shrinks what the feedback is worth the most is what it is there for.
    main_arm = min(knob_arms, key=lambda arm: ratios[arm]) if knob_arms else None
    main_knob = {"encoder bias 0": "encoder bias", "load 0": "load step"}.get(main_arm)
    text = [
        "",
        f"Settled ISE θ1 (t ≥ 10 s, rad²·s), median [95th percentile] over {data['n']} held-out realistic scenarios, for the "
        f"tuned sp of `{data['gains']}` with its delayed outer feedback on and cut (the LESO sees the predictor's ŷ alone), "
        "and tuned smc alone; each row fixes the named knobs at 0. Made by `python tuning/feedback_ablation.py` (docs/tuning.md).",
        "",
        "- Cut, the median is " + ", ".join(f"{_worse_or_better(ratios[arm])} {('as drawn' if arm == 'as drawn' else 'with the ' + arm)}"
                                              for arm in arms) + "."
        + (f" Removing the {main_knob} shrinks what the delayed feedback is worth the most: in this architecture the slow, delayed "
           "outer loop is there for what the inner SMC cannot see or reject, a bias of its encoders (≤ 0.02 rad) and a load step (no "
           "integral action on θ1, rejected only in proportion to its stiffness)." if main_knob else ""),
    ]
    if smc is not None:
        s_on, s_cut, s_smc = (r["ise_theta1_settled"]["p50"] for r in (on, cut, smc))
        if s_smc <= s_on or s_cut > s_smc:
            text.append(f"- The inner SMC alone, which sees the undelayed (biased) joint state and the reference's derivatives, reaches "
                        f"{g(s_smc)}, against the tuned sp's {g(s_on)} and {g(s_cut)} cut: as tuned, the LADRC's command, which becomes "
                        "the SMC's position reference, costs more than the outer loop's correction wins. The paper's claim that the SP is "
                        "what makes the delayed loop usable holds against the cut loop at best, not against the inner loop without an "
                        "outer one.")
        else:
            share = (s_smc - s_cut) / (s_smc - s_on)
            text.append(f"- The tuned sp reaches {g(s_on)}, 1/{s_smc / s_on:.1f} of the inner SMC alone's {g(s_smc)} (tuned on the same "
                        f"scenarios and loss). With its outer feedback cut it still reaches {g(s_cut)}: {share:.0%} of the gap to smc "
                        "alone is the cascade without the delayed measurement (its inner loop and the LADRC's command), the rest the "
                        "delayed feedback through the Smith predictor. "
                        + (f"The paper's claim that the SP makes the delayed loop usable holds: with it the median is {ratio:.2f}× "
                           f"better than cut and {s_smc / s_on:.1f}× better than the inner loop without an outer one."
                           if ratio > 1.0 else f"The delayed feedback does not pay here: cut, the median is {ratio:.2f}× the tuned one."))
    return out + text


def bottom_line(v: dict, s: dict, mc: dict, meta: dict) -> list[str]:
    """About five lines, every number computed."""
    smc_gains = table2()[0]
    force_runs = sorted({run for f in FIGURES if "peak_ef" in f.paper for run in f.runs})
    paper_peaks = [value for f in FIGURES for value in f.paper.get("peak_ef", ())]
    ours = [s[run]["peak_ef_settled"] for run in force_runs]
    kf0 = [s["smc_step_kf0"]["peak_ef_settled"], s["smc_uniform_kf0"]["peak_ef_settled"]]
    # The ISEs the paper reports for SMC and the LADRC schemes (its MPC's are of legjax's size).
    paper_ise = [v for f in FIGURES for key, values in f.paper.items() if key.startswith("ise")
                 for run, v in zip(f.runs, values) if not run.startswith("mpc")]  # fmt: skip
    distance = max(abs(t - nearest_crossing(t, meta["singular_crossings"])) for c, _, _, t in PAPER_FORCE_PEAKS if c in ("C2", "C3"))
    theta2_ratio = s["smc_uniform"]["ise_theta2"] / s["smc_uniform"]["ise_theta1"]
    return [
        f"- **Position (θ1).** C1: {v['C1']['verdict']}. C3: {v['C3']['verdict'].split(';')[0]}. C4: {v['C4']['verdict']}. "
        f"C5: {v['C5']['verdict']}.",
        f"- **Force.** C2 {v['C2']['verdict']}; C3 {v['C3']['verdict'].split(';')[1].strip()}; C6: {v['C6']['verdict']}. "
        f"legjax solves the force loop exactly, which divides every disturbance's force error by 1 + K_f = {1 + float(smc_gains.Kf):g}: "
        f"its peaks after {T_SETTLE:g} s are {g(min(ours))}-{g(max(ours))} N where the paper's are {g(min(paper_peaks))}-"
        f"{g(max(paper_peaks))} N; with K_f → 0 SMC's are {g(min(kf0))}-{g(max(kf0))} N, the paper's size.",
        f"- **Windows.** The paper's force peaks all come after the start-up, so the peaks after t = {T_SETTLE:g} s are the main "
        f"comparison; those of C2 and C3 sit within {distance:.2f} s of a crossing of sin θ1d = 0, where legjax masks the force "
        f"(|sin θ1| < {S_MIN:g}) and shows the unmasked value beside. A run that diverges is measured up to its divergence only.",
        f"- **Absolute values.** The paper's ISEs of SMC and the LADRC schemes ({g(min(paper_ise))} to {g(max(paper_ise))}) are out of reach of any run that starts "
        f"{initial_error():g} rad off its reference, and on the constraint ISE θ2 = {theta2_ratio:.3g}·ISE θ1 (MODEL.md §7) where the paper has them "
        "about equal: legjax compares orderings and ratios.",
    ]


def grid_text(values) -> str:
    """A grid as the text reads it: its irregular head, then its evenly spaced tail as 'a, b, …, z'."""
    v = [float(x) for x in values]
    if len(v) < 5:
        return ", ".join(f"{x:g}" for x in v)
    step = v[-1] - v[-2]
    start = len(v) - 2
    while start > 0 and abs((v[start] - v[start - 1]) - step) < 1e-9:
        start -= 1
    head, tail = v[:start], v[start:]
    if len(tail) < 4:
        return ", ".join(f"{x:g}" for x in v)
    return ", ".join([f"{x:g}" for x in head] + [f"{tail[0]:g}", f"{tail[1]:g}", "…", f"{tail[-1]:g}"])


def trained_on() -> str:
    """The training seeds of the committed tuned gains, read from their gains.json files."""
    seeds = {scheme: json.loads((ROOT / path).read_text())["train_seeds"] for scheme, path in TUNED.items()}
    def span(s):
        return f"{min(s)}-{max(s)}" if s == list(range(min(s), max(s) + 1)) else ", ".join(map(str, s))
    common = max(set(map(tuple, seeds.values())), key=lambda t: sum(tuple(s) == t for s in seeds.values()))
    others = [f"{span(s)} for {scheme}" for scheme, s in seeds.items() if tuple(s) != common]
    return f"seeds {span(list(common))}" + (f" ({', '.join(others)})" if others else "")
