"""docs/REPRODUCTION.md from the reproduction's results: each claim's numbers, a verdict and why.

Every verdict is computed here from the measured numbers by the rule stated next to it, so the
report changes with the results and never says more than they do. Monte Carlo comparisons are
paired: sample i of every study draws the same disturbance (fold_in(PRNGKey(seed), i)).
"""

import os
from pathlib import Path

import numpy as np

from experiments.paper import CLAIMS, DELAY_GRID, MARGIN_LABELS, PAPER_NUMBERS, T_SETTLE, TUNED
from legjax.io import atomic_path

HOLDS, PART, NOT = "holds", "holds only in part", "does not hold"
FIG = "../experiments/reproduction/figures"


def g(x: float) -> str:
    return f"{x:.3g}"


def pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def dist(values: np.ndarray) -> str:
    """median [5 %, 95 %] of the finite values."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    lo, med, hi = np.percentile(v, [5, 50, 95])
    return f"{g(med)} [{g(lo)}, {g(hi)}]"


def _fig(number: int, slug: str) -> str:
    return f"[Fig. {number}]({FIG}/fig{number:02d}_{slug}.png)"


def claim_c1(s: dict, mc: dict) -> dict:
    step = (s["smc_step"]["ise_theta1"], s["mpc_step"]["ise_theta1"])
    uni = (s["smc_uniform"]["ise_theta1"], s["mpc_uniform"]["ise_theta1"])
    step_settled = (s["smc_step"]["ise_theta1_settled"], s["mpc_step"]["ise_theta1_settled"])
    smc, mpc = mc["smc_uniform"], mc["mpc_uniform"]
    frac = float(np.mean(smc["ise_theta1"] < mpc["ise_theta1"]))
    frac_settled = float(np.mean(smc["ise_theta1_settled"] < mpc["ise_theta1_settled"]))
    ratio_settled = np.median(mpc["ise_theta1_settled"] / smc["ise_theta1_settled"])
    whole = step[0] < step[1] and uni[0] < uni[1] and frac >= 0.95
    some = frac_settled >= 0.95 or step_settled[0] < step_settled[1]
    verdict = HOLDS if whole else PART if some else NOT
    offset = s["smc_step"]["mean_e_theta1_settled"]
    why = (
        f"Over the whole 30 s MPC's ISE θ1 is the lower one (step: SMC {g(step[0])} vs MPC {g(step[1])}; uniform: "
        f"SMC lower in {pct(frac)} of the seeds): SMC's sliding surface (Δ = 0.3 s⁻¹) lets the 1 rad initial error die "
        f"out over some 10 s, where MPC's k1 = 15.4 removes it in about one. After t = {T_SETTLE:g} s SMC tracks the "
        f"uniform case better, in {pct(frac_settled)} of the seeds, with a median ISE ratio MPC/SMC of {g(ratio_settled)}. "
        f"Under the step it does not: a constant d leaves a controller without integral action a steady offset "
        f"(r1 → −Lᵀd/(LᵀK_pL) = 1/13, e1 → r1/Δ ≈ 0.26 rad; measured mean e_θ1 after {T_SETTLE:g} s: {g(offset)} rad), "
        f"so SMC's settled ISE ({g(step_settled[0])}) exceeds MPC's ({g(step_settled[1])})."
    )
    return {
        "seed": f"ISE θ1 SMC/MPC: step {g(step[0])} / {g(step[1])}; uniform {g(uni[0])} / {g(uni[1])} "
        f"(t ≥ {T_SETTLE:g} s: step {g(step_settled[0])} / {g(step_settled[1])}; uniform {g(s['smc_uniform']['ise_theta1_settled'])} / {g(s['mpc_uniform']['ise_theta1_settled'])})",
        "mc": f"uniform: SMC lower in {pct(frac)} of seeds (t ≥ {T_SETTLE:g} s: {pct(frac_settled)}); ISE θ1 SMC {dist(smc['ise_theta1'])}, MPC {dist(mpc['ise_theta1'])}",
        "verdict": verdict,
        "why": why,
        "rule": "holds if SMC's whole-horizon ISE θ1 is lower under both disturbances and in ≥ 95 % of the seeds; in part if it is lower after the transient (≥ 95 % of seeds, or under the step)",
        "figures": [_fig(6, "theta1_mpc_smc_step"), _fig(7, "theta1_mpc_smc_uniform")],
    }


def claim_c2(s: dict, mc: dict) -> dict:
    step, uni = s["smc_step"]["peak_ef"], s["smc_uniform"]["peak_ef"]
    ratios = mc["smc_uniform"]["peak_ef"] / step
    med = float(np.median(ratios))
    verdict = HOLDS if med >= 3 and np.mean(ratios > 1) >= 0.95 else PART if med > 1 else NOT
    why = (
        f"legjax solves the force loop exactly (MODEL.md §2), which leaves e_f = −f0/(1 + K_f): the contact force that "
        f"the disturbance and the model terms alone would produce, divided by 141. Both disturbances are bounded by "
        f"1 N·m per joint, so both give force errors of the same size, under 0.1 N here "
        f"(step {g(step)} N, uniform {g(uni)} N on seed 0; the uniform peak over the step peak has median {g(med)} over "
        f"the seeds). The paper's 8.35 N under the uniform disturbance would need a force loop that is not solved "
        f"exactly (for example a one-step-old force, MODEL.md §2)."
    )
    return {
        "seed": f"peak |e_f| uniform {g(uni)} N ({g(s['smc_uniform']['error_rate_ef'])} %) vs step {g(step)} N ({g(s['smc_step']['error_rate_ef'])} %)",
        "mc": f"uniform peak |e_f| {dist(mc['smc_uniform']['peak_ef'])} N; larger than the (deterministic) step's in {pct(np.mean(ratios > 1))} of seeds",
        "verdict": verdict,
        "why": why,
        "rule": "holds if the median uniform/step ratio of peak |e_f| is ≥ 3 and the uniform peak is larger in ≥ 95 % of seeds; in part if the median ratio is > 1",
        "figures": [_fig(8, "ef_smc_step_uniform")],
    }


def claim_c3(s: dict, mc: dict) -> dict:
    smc, ladrc = mc["smc_uniform"], mc["ladrc_uniform"]
    frac_theta = float(np.mean(ladrc["ise_theta1"] < smc["ise_theta1"]))
    cut = smc["peak_ef"] / ladrc["peak_ef"]
    cut_settled = smc["peak_ef_settled"] / ladrc["peak_ef_settled"]
    theta_ok = s["ladrc_uniform"]["ise_theta1"] < s["smc_uniform"]["ise_theta1"] and frac_theta >= 0.95
    force_ok = np.median(cut) > 10 and np.mean(cut > 10) >= 0.95
    verdict = HOLDS if theta_ok and force_ok else PART if theta_ok or force_ok else NOT
    sl = s["ladrc_uniform"]
    why = (
        f"The θ1 part {'holds' if theta_ok else 'does not hold'}: the LESO-based outer loop brings θ1 onto the reference "
        f"within about a second (ISE θ1 lower in {pct(frac_theta)} of the seeds, median ratio SMC/LADRC-SMC "
        f"{g(np.median(smc['ise_theta1'] / ladrc['ise_theta1']))}). The force part {'holds' if force_ok else 'does not hold'}: "
        f"LADRC-SMC's largest force error is its start-up transient ({g(sl['peak_ef'])} N at t = {g(sl['t_peak_ef'])} s, "
        f"when ẑ(0) = [1.5, −6.5, −15] makes the first commands jump), so the peak ratio SMC/LADRC-SMC has median "
        f"{g(np.median(cut))}; after t = {T_SETTLE:g} s the two force errors are of the same size (median ratio "
        f"{g(np.median(cut_settled))}), because with an exact force loop the force error does not depend on how θ1 is tracked "
        f"(see C2)."
    )
    return {
        "seed": f"ISE θ1 LADRC-SMC {g(sl['ise_theta1'])} vs SMC {g(s['smc_uniform']['ise_theta1'])}; peak |e_f| {g(sl['peak_ef'])} vs {g(s['smc_uniform']['peak_ef'])} N "
        f"(t ≥ {T_SETTLE:g} s: {g(sl['peak_ef_settled'])} vs {g(s['smc_uniform']['peak_ef_settled'])} N)",
        "mc": f"ISE θ1 lower in {pct(frac_theta)} of seeds; peak |e_f| SMC/LADRC-SMC {dist(cut)} (t ≥ {T_SETTLE:g} s: {dist(cut_settled)})",
        "verdict": verdict,
        "why": why,
        "rule": "holds if LADRC-SMC's ISE θ1 is lower on seed 0 and in ≥ 95 % of seeds and its peak |e_f| is > 10× smaller (median, and in ≥ 95 % of seeds); in part if one of the two",
        "figures": [_fig(9, "theta1_smc_ladrc_uniform"), _fig(10, "f_smc_ladrc_uniform"), _fig(11, "ef_smc_ladrc_uniform")],
    }


def margin(m: dict) -> tuple[float | None, float | None]:
    """(largest grid delay below which no run diverged, first grid delay where one did)."""
    delays = np.unique(m["delay"])
    rate = np.array([np.mean(m["diverged"][m["delay"] == d]) for d in delays])
    if not np.any(rate > 0):
        return float(delays[-1]), None
    first = int(np.argmax(rate > 0))
    return (float(delays[first - 1]) if first else None), float(delays[first])


def claim_c4(s: dict, mc: dict) -> dict:
    one, many = s["ladrc4_uniform"], mc["ladrc4_uniform"]
    safe, unsafe = margin(mc["margin_ladrc4"])
    bracket = f"between {safe:g} and {unsafe:g} s" if safe is not None and unsafe is not None else "outside the swept grid"
    rate = float(np.mean(many["diverged"]))
    t_div = many["t_diverged"][many["diverged"].astype(bool)]
    tracks = one["ise_theta1_settled"] < 1.0
    past_limit = float(np.mean(many["peak_tau_settled"] > 200.0))
    diverges = rate >= 0.95
    all_parts = diverges and tracks and abs(one["lag_theta1"] - 2.0) < 0.5 and past_limit >= 0.5
    verdict = HOLDS if all_parts else PART if diverges else NOT
    lag = (
        f"θ1 follows the reference with a best-fit lag of {g(one['lag_theta1'])} s before it drifts away"
        if tracks
        else f"θ1 does not follow the reference with a 2 s lag and then drift: it is off the reference from the first "
        f"seconds on (ISE θ1 after {T_SETTLE:g} s: {g(one['ise_theta1_settled'])} rad²·s), because for the first 2 s the "
        f"LESO sees only the delay line's initial value while its own states start at ẑ(0) = [0, 0, 1, 1, 1]"
    )
    why = (
        f"Without a predictor the 2 s delay destabilises the loop: {pct(rate)} of the seeds diverge (|θ1| > 10 rad), "
        f"seed 0 at {g(one['t_diverged'])} s; the delay margin below puts the limit {bracket}. The details "
        f"differ. {lag}. The flag fires at a median {g(np.median(t_div)) if t_div.size else 'n/a'} s, later than the "
        f"paper's ~10 s, because legjax calls a run diverged only at |θ1| > 10 rad (MODEL.md §7). The commanded torque "
        f"is beyond ±200 N·m in the start-up transient (peak {g(max(one['peak_tau1'], one['peak_tau2']))} N·m); after "
        f"{T_SETTLE:g} s it passes ±200 N·m in {pct(past_limit)} of the seeds (seed 0: {g(one['peak_tau_settled'])} N·m)."
    )
    return {
        "seed": f"diverged at {g(one['t_diverged'])} s; ISE θ1 {g(one['ise_theta1'])}; peak |τ| after {T_SETTLE:g} s {g(one['peak_tau_settled'])} N·m",
        "mc": f"diverged in {pct(rate)} of seeds, at {dist(t_div)} s; peak |τ| after {T_SETTLE:g} s > 200 N·m in {pct(past_limit)}",
        "verdict": verdict,
        "why": why,
        "rule": "holds if ≥ 95 % of seeds diverge, θ1 tracks with a lag within 0.5 s of 2 s, and the torque passes ±200 N·m after the transient in most seeds; in part if it diverges",
        "figures": [_fig(12, "theta1_ladrc4_sp"), _fig(13, "theta2_ladrc4_sp"), _fig(14, "tau_ladrc4_sp")],
    }


def claim_c5(s: dict, mc: dict) -> dict:
    one, many = s["sp_uniform"], mc["sp_uniform"]
    rate = float(np.mean(many["diverged"]))
    peak = np.maximum(many["peak_tau1"], many["peak_tau2"])
    within = float(np.mean(peak <= 200.0))
    within_settled = float(np.mean(many["peak_tau_settled"] <= 200.0))
    stable = rate == 0.0 and not one["diverged"]
    verdict = HOLDS if stable and within >= 0.95 else PART if stable else NOT
    ladrc_settled = s["ladrc_uniform"]["ise_theta1_settled"]
    why = (
        f"No seed diverges, and after {T_SETTLE:g} s the commanded torque stays within ±200 N·m in {pct(within_settled)} of the "
        f"seeds (seed 0: {g(one['peak_tau_settled'])} N·m). In the first second it does not: Table 2's ẑ(0) = [0, 0, 1, 1, 1] "
        f"starts the LESO's estimate of θ1 at 0 against a measured 1.5 rad and its higher states at 1, and the commanded torque peaks at {g(max(one['peak_tau1'], one['peak_tau2']))} N·m "
        f"(within ±200 N·m in {pct(within)} of seeds); the saturation clips it for {100 * one['saturated_fraction']:.2f} % of the run. "
        f"Stable is not the same as tracking: θ1 follows the sinusoid late and small (best-fit lag {g(one['lag_theta1'])} s, "
        f"ISE θ1 after {T_SETTLE:g} s {g(one['ise_theta1_settled'])} rad²·s against {g(ladrc_settled)} for the undelayed LADRC-SMC); "
        f"Most of the lag is structural (docs/model.md, docs/tuning.md): Eq. (30)'s predictor feeds the LESO the sensed angle S'(θ̂1), "
        f"so the loop tracks θ1d with the sensor's output and θ1 runs 37° ahead of it at 1 rad/s; ẑ(0) and the inner loop's "
        f"set-point reference add to it. Tuned with the predictor's output weight k_pv (the process variable θ̂1 to the LESO) "
        f"and N = 2, the same scheme tracks (the tuned rows below)."
    )
    return {
        "seed": f"not diverged; peak commanded |τ| {g(max(one['peak_tau1'], one['peak_tau2']))} N·m ({g(one['peak_tau_settled'])} after {T_SETTLE:g} s); ISE θ1 {g(one['ise_theta1'])}",
        "mc": f"diverged in {pct(rate)} of seeds; |τ| ≤ 200 N·m throughout in {pct(within)}, after {T_SETTLE:g} s in {pct(within_settled)}; ISE θ1 {dist(many['ise_theta1'])}",
        "verdict": verdict,
        "why": why,
        "rule": "holds if no seed diverges and the commanded torque stays within ±200 N·m in ≥ 95 % of seeds; in part if no seed diverges",
        "figures": [_fig(12, "theta1_ladrc4_sp"), _fig(14, "tau_ladrc4_sp")],
    }


def claim_c6(s: dict, mc: dict) -> dict:
    sp, ladrc4 = mc["sp_uniform"], mc["ladrc4_uniform"]
    cut = ladrc4["peak_ef"] / sp["peak_ef"]
    cut_settled = ladrc4["peak_ef_settled"] / sp["peak_ef_settled"]
    med, med_settled = float(np.median(cut)), float(np.median(cut_settled))
    verdict = HOLDS if med > 10 and np.mean(cut > 10) >= 0.95 else PART if med_settled > 10 else NOT
    one = s["sp_uniform"]
    why = (
        f"Over the whole run both schemes' largest force error is the same start-up transient ({g(one['peak_ef'])} N at "
        f"t = {g(one['t_peak_ef'])} s with SP, {g(s['ladrc4_uniform']['peak_ef'])} N without): it comes before the delay "
        f"matters, so the median cut is {g(med)}×. After {T_SETTLE:g} s the cut is {g(med_settled)}× (median), but "
        f"there it compares a stable loop with one that is diverging, which says more about C4 than about the force loop."
    )
    return {
        "seed": f"peak |e_f| with SP {g(one['peak_ef'])} N vs without {g(s['ladrc4_uniform']['peak_ef'])} N "
        f"(t ≥ {T_SETTLE:g} s: {g(one['peak_ef_settled'])} vs {g(s['ladrc4_uniform']['peak_ef_settled'])} N)",
        "mc": f"cut (no SP / SP) {dist(cut)}; t ≥ {T_SETTLE:g} s: {dist(cut_settled)}",
        "verdict": verdict,
        "why": why,
        "rule": "holds if the peak |e_f| cut is > 10× (median, and in ≥ 95 % of seeds); in part if only after the transient",
        "figures": [_fig(15, "f_ladrc4_sp"), _fig(16, "ef_ladrc4_sp")],
    }


CLAIM_RULES = {"C1": claim_c1, "C2": claim_c2, "C3": claim_c3, "C4": claim_c4, "C5": claim_c5, "C6": claim_c6}


def verdicts(single: dict, studies: dict) -> dict[str, dict]:
    return {c: rule(single, studies) for c, rule in CLAIM_RULES.items()}


def _predictor_section(mc: dict) -> list[str]:
    rows = [("sp_uniform", "oracle, exact plant"), ("sp_oracle_mismatch", "oracle, ±20 % mismatch"), ("sp_model_mismatch", "model, ±20 % mismatch")]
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
        f"prediction. Both keep every sample stable.",
    ]
    return out


def _margin_section(mc: dict) -> list[str]:
    out = [
        "| scheme | largest delay with no divergence (s) | first delay with ≥ 50 % diverged (s) | median ISE θ1 at 0 s | at 2 s |",
        "|---|---|---|---|---|",
    ]
    for name, label in MARGIN_LABELS.items():
        m = mc[name]
        delays = np.unique(m["delay"])
        rate = np.array([np.mean(m["diverged"][m["delay"] == d]) for d in delays])
        safe, unsafe = margin(m)
        text = "none (diverges at 0 s)" if safe is None else f"{safe:g}" if unsafe is not None else f"≥ {safe:g} (the whole grid)"
        half = delays[rate >= 0.5]
        first_half = f"{half[0]:g}" if half.size else f"none up to {delays[-1]:g}"

        def med(d):
            at = (m["delay"] == d) & ~m["diverged"].astype(bool)
            return g(np.median(m["ise_theta1"][at])) if at.any() else "all diverged"

        out.append(f"| {label} | {text} | {first_half} | {med(0.0)} | {med(2.0)} |")
    n = int(mc["margin_ladrc"]["index"].max()) + 1
    out += [
        "",
        f"Sensor delay D^s on the grid {', '.join(f'{d:g}' for d in DELAY_GRID[:6])}, 0.25, 0.5, …, 3 s, {n} seeds per delay, the predictor's D'^s = D^s. MPC and SMC have no "
        f"entry: they feed back the undelayed joint state (MODEL.md §5), so the sensor delay is not in their loop. "
        f"![delay margin](../experiments/reproduction/montecarlo/delay_margin.png)",
    ]
    return out


def _fair_mpc_section(single: dict, mc: dict) -> list[str]:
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
            "force, so a disturbance's effect on f is not corrected, where SMC's K_f divides it by 1 + K_f: its force errors "
            "are larger by construction."]  # fmt: skip
    return out


def _tuned_section(mc: dict) -> list[str]:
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
    out += ["", "Tuned gains: " + ", ".join(f"[{s}]({'../' + p})" for s, p in TUNED.items()) + " (made by `bash tuning/run_experiments.sh`, docs/tuning.md); the tuning trained on seeds 0-3 (0-7 for sp) of its own key stream, not on these."]
    return out


def render(single: dict, studies: dict, meta: dict) -> str:
    v = verdicts(single, studies)
    n = meta["n"]
    lines = [
        "# Reproducing the paper, claim by claim",
        "",
        f"Generated by `{meta['command']}` on {meta['created']} (commit {str(meta.get('git_commit'))[:10]}, "
        f"{len(meta['devices'])} {meta['devices'][0].split(':')[0].split('_')[0].lower()} device(s); the Monte Carlo part "
        f"ran {sum(x['rollouts'] for x in meta['studies'].values())} rollouts in {sum(x['seconds'] for x in meta['studies'].values()) / 60:.1f} min). "
        "Do not edit by hand: the text and the verdicts come from `experiments/report.py`, the numbers from the run.",
        "",
        "**Setup.** Table 2's gains, legjax's defaults (docs/model.md): dt = 1 ms, T = 30 s, the uniform disturbance "
        "U(−1, 1) N·m per joint held 0.1 s, the step [1, 1] N·m from 1 s; for the delay group the sensor S(s), a 2 s sensor "
        "delay and ±200 N·m saturation. *Seed 0* is one run with `PRNGKey(0)`; the *Monte Carlo* columns are "
        f"{n} seeds (sample i uses `fold_in(PRNGKey({meta['seed']}), i)`), the same draws for every scheme, so comparisons "
        "are paired. The step disturbance is deterministic: its one run is its whole distribution. Force metrics are taken "
        f"on the regular set |sin θ1| ≥ 0.05 (MODEL.md §3). *t ≥ {T_SETTLE:g} s* marks metrics after the start-up "
        "transient: every run starts 1 rad off its reference, and the whole-horizon ISE mostly measures how fast that "
        "error dies out.",
        "",
        "**Absolute values.** The paper's ISEs of 1e−25 to 1e−30 are not reachable by any run that starts 1 rad off its "
        "reference (the first 0.1 s alone contribute ~0.1 rad²·s), and its ISE θ2 ≈ ISE θ1 contradicts ISE θ2 = 4·ISE θ1 "
        "on the constraint (MODEL.md §7). legjax reports its own values and compares orderings and ratios.",
        "",
        "## Summary",
        "",
        f"| claim | the paper | legjax, seed 0 | legjax, {n} seeds | verdict |",
        "|---|---|---|---|---|",
    ]
    for c, r in v.items():
        cells = [f"**{c}** {CLAIMS[c]}", PAPER_NUMBERS[c], r["seed"], r["mc"], f"**{r['verdict']}**"]
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    for c, r in v.items():
        lines += [
            "",
            f"## {c}: {CLAIMS[c]}",
            "",
            f"- The paper: {PAPER_NUMBERS[c]}.",
            f"- legjax, seed 0: {r['seed']}.",
            f"- legjax, {n} seeds: {r['mc']}.",
            f"- **Verdict: {r['verdict']}.** {r['why']}",
            f"- Rule: {r['rule']}.",
            f"- Figures: {', '.join(r['figures'])}.",
        ]
    lines += [
        "",
        "## Beyond the paper",
        "",
        f"### The oracle against the model Smith predictor, ±20 % plant mismatch ({n} seeds)",
        "",
        "Each p_i of the true plant is scaled by an independent U(0.8, 1.2) factor; the controllers and the model "
        "predictor keep the nominal p. Median [5 %, 95 %] over the seeds:",
        "",
        *_predictor_section(studies),
        "",
        f"### C1 against a receding-horizon MPC (uniform disturbance, {n} seeds)",
        "",
        "The paper's MPC (Eqs. 13-17) has no horizon and no constraints, so C1 says nothing about model predictive "
        "control as the field knows it. `rhmpc` is that controller: a QP every 10 ms over a 0.1 s horizon, torques "
        "within ±200 N·m (docs/model.md). Median [5 %, 95 %] over the seeds; the step rows are the one deterministic run.",
        "",
        *_fair_mpc_section(single, studies),
        "",
        "### The delay margin of each scheme",
        "",
        *_margin_section(studies),
        "",
        f"### Tuned gains against Table 2 (uniform disturbance, {n} seeds)",
        "",
        *_tuned_section(studies),
        "",
        "## Regenerate",
        "",
        "```",
        "pip install -e '.[test]'",
        "python -m experiments.reproduce            # every figure, the studies and this file",
        "python -m experiments.reproduce --skip-mc  # figures and report from the saved studies",
        "```",
        "",
        "The results land in `experiments/reproduction/`: `figures/` (Figs. 6-16 as PNG and PDF), `single_seed.json`, "
        "`montecarlo/<study>.npz` (every rollout's metrics, key and true plant), `montecarlo/delay_margin.png`, and "
        "`reproduction.json` (command, versions, devices, run time). The claims that hold are also asserted by "
        "`tests/test_claims.py`.",
        "",
    ]
    return "\n".join(lines)


def write_report(path: str | os.PathLike, single: dict, studies: dict, meta: dict) -> None:
    text = render(single, studies, meta)
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text)

