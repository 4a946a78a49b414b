"""The paper's claims (MODEL.md §8) as legjax finds them, each on full 30 s runs with Table 2's gains.

docs/REPRODUCTION.md gives the verdicts over 256 seeds; these tests pin the parts that hold on
seed 0 and the model facts that explain the parts that do not.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import legjax

ROOT = Path(__file__).resolve().parent.parent
T_SETTLE = 10.0


def _run(scheme, disturbance="uniform", seed=0):
    return legjax.run(scheme, disturbance=disturbance, seed=seed, t_settle=T_SETTLE)


@pytest.fixture(scope="module")
def runs():
    names = {"smc_step": ("smc", "step"), "mpc_uniform": ("mpc", "uniform"), "smc_uniform": ("smc", "uniform"),
             "ladrc_uniform": ("ladrc", "uniform"), "ladrc4_uniform": ("ladrc4", "uniform"), "sp_uniform": ("sp", "uniform")}  # fmt: skip
    return {name: _run(*args) for name, args in names.items()}


def test_c4_c5_the_delay_destabilises_ladrc4_and_the_smith_predictor_keeps_it_stable(runs):
    ladrc4, sp = runs["ladrc4_uniform"].metrics, runs["sp_uniform"].metrics
    assert ladrc4["diverged"] and 10.0 < ladrc4["t_diverged"] < 30.0
    assert not sp["diverged"]
    assert sp["ise_theta1"] < ladrc4["ise_theta1"] / 10
    # C5 after the start-up transient: the commanded torque stays inside the ±200 N·m motor limit.
    assert sp["peak_tau_settled"] < 200.0


def test_c3_ladrc_smc_tracks_theta1_better_than_smc(runs):
    assert runs["ladrc_uniform"].metrics["ise_theta1"] < runs["smc_uniform"].metrics["ise_theta1"] / 5


def test_c1_after_the_transient_smc_tracks_better_than_mpc_under_the_uniform_disturbance(runs):
    smc, mpc = runs["smc_uniform"].metrics, runs["mpc_uniform"].metrics
    assert smc["ise_theta1_settled"] < mpc["ise_theta1_settled"] / 5
    assert smc["ise_theta1"] > mpc["ise_theta1"]  # …but over the whole horizon MPC's faster transient wins


def test_c1_under_the_step_smc_keeps_the_steady_offset_of_a_controller_without_integral_action(runs):
    """With d constant the sliding variable settles at r1 = −Lᵀd / (LᵀK_pL) and e1 at r1/Δ (sign: e = ref − θ)."""
    traj = runs["smc_step"].trajectory
    L = np.array([1.0, -2.0])
    Kp, Delta, d = np.diag([5.0, 2.0]), 0.3, np.array([1.0, 1.0])
    offset = -(L @ d) / (L @ Kp @ L) / Delta
    t = np.asarray(traj.t)
    e1 = np.asarray(traj.theta_ref)[:, 0] - np.asarray(traj.theta)[:, 0]
    late = t >= 20.0
    assert offset == pytest.approx(1 / 13 / 0.3)
    assert np.mean(e1[late]) == pytest.approx(offset, rel=0.1)


def test_c2_with_the_exact_force_loop_both_disturbances_give_force_errors_of_the_same_size(runs):
    """The paper's 10× (8.35 N vs 0.82 N) does not appear: e_f = −f0 / (1 + K_f) under either disturbance."""
    step, uniform = runs["smc_step"].metrics["peak_ef"], runs["smc_uniform"].metrics["peak_ef"]
    assert max(step, uniform) < 0.2
    assert 1 / 3 < uniform / step < 3


def test_the_committed_report_is_the_render_of_the_committed_results():
    """docs/REPRODUCTION.md says exactly what experiments/reproduction holds: nobody edited one without the other."""
    from experiments import reproduce
    from experiments.report import render

    out = ROOT / "experiments" / "reproduction"
    single = json.loads((out / "single_seed.json").read_text())["runs"]
    meta = json.loads((out / "reproduction.json").read_text())
    text = render(single, reproduce._load_studies(out), meta)
    committed = (ROOT / "docs" / "REPRODUCTION.md").read_text()
    assert text == committed
