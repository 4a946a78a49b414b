"""Gain tuning: the space, the loss, exact gradients, determinism, resume, and bad input."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import legjax
from legjax.tune import main
from legjax.tuning import TuneOptions, Tuner, Weights, available, make_objective, make_space
from legjax.tuning import checkpoint as ckpt
from legjax.tuning.batches import keys_of
from legjax.tuning.objective import batch_metrics_jit, loss_from_metrics, normalisers, peak_excess


def test_space_round_trip_and_subsets():
    gains = legjax.table2_gains("sp")
    space = make_space("sp")
    z0 = [f"z0_{i}" for i in range(1, 6)]
    assert space.labels == ["omega_o", "omega_c", "b0", "Kp1", "Kp2", "Kf", "Delta", "k_ff", *z0, "k_pv"] == available("sp")
    assert make_space("sp", order=2).labels[-4:] == ["z0_1", "z0_2", "z0_3", "k_pv"] == available("sp", 2)[-4:]
    back = space.decode(space.encode(gains), gains)
    for a, b in zip(gains, back):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15)
    # ẑ(0) and k_ff move in linear space (ẑ(0) has either sign, k_ff starts at 0), the rest in log space.
    phi = space.encode(gains)
    np.testing.assert_array_equal(np.asarray(phi[7:]), [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0])
    assert float(phi[0]) == pytest.approx(np.log(5.0))
    lin = make_space("sp", ["z0", "k_ff"])
    moved = lin.decode(jnp.asarray([0.25, 1.5, -2.0, 0.0, 3.0, -1.0]), gains)
    assert float(moved.k_ff) == 0.25 and np.asarray(moved.z0).tolist() == [1.5, -2.0, 0.0, 3.0, -1.0]
    np.testing.assert_array_equal(np.asarray(lin.project(jnp.asarray([2.0, 60.0, -60.0, 0.0, 0.0, 0.0]))), [1.0, 50.0, -50.0, 0.0, 0.0, 0.0])
    assert [t.label for t in make_space("ladrc").tunables][-4:] == ["k_ff", "z0_1", "z0_2", "z0_3"]
    sub = make_space("sp", ["Kp", "b0"])
    assert sub.labels == ["b0", "Kp1", "Kp2"]
    moved = sub.decode(jnp.log(jnp.asarray([50.0, 7.0, 3.0])), gains)
    assert float(moved.b0) == pytest.approx(50.0) and np.allclose(moved.Kp, [7.0, 3.0]) and float(moved.omega_o) == 5.0
    mpc = make_space("mpc")
    tied = mpc.decode(jnp.log(jnp.asarray([20.0, 6.0])), legjax.table2_gains("mpc"))
    assert float(tied.k3) == pytest.approx(20.0)  # Eq. (17): k3 = k1


def test_space_errors():
    with pytest.raises(ValueError, match=r"unknown tunable\(s\) \['Ki'\] for scheme 'smc'"):
        make_space("smc", ["Ki"])
    with pytest.raises(ValueError, match="omega_o"):
        make_space("smc", ["omega_o"])
    with pytest.raises(ValueError, match="exclude the starting value 140.0"):
        Tuner(TuneOptions("smc", bounds=(("Kf", 1.0, 100.0),), T=2.0, short_T=1.0))
    with pytest.raises(ValueError, match="0 < lower < upper"):
        make_space("smc", bounds={"Kf": (10.0, 1.0)})
    assert make_space("sp", bounds={"z0_1": (-2.0, 3.0)}).tunables[8].lower == -2.0  # linear: any sign
    with pytest.raises(ValueError, match="lower < upper, both finite"):
        make_space("sp", bounds={"z0": (1.0, -1.0)})


def test_torque_penalty_against_numpy():
    """P_τ as the scan folds it (rollout_metrics) and over a stored trajectory (compute_metrics), against
    NumPy on the commanded torques of a run that saturates (Table 2's sp: ±1600 N·m at start-up)."""
    config, params = legjax.configure("sp", T=2.5)
    key = jax.random.PRNGKey(3)
    tau = np.asarray(legjax.rollout(config, params, key).tau)
    expected = sum(max(abs(v) - 200, 0) ** 2 for v in tau[:-1].ravel()) / 200**2 * 1e-3
    assert expected > 1.0  # the run does exceed the limit
    streamed = legjax.rollout_metrics(config, params, key)["torque_penalty"]
    stored = legjax.compute_metrics(legjax.rollout(config, params, key), config.dt, torque_limit=params.torque_limit)["torque_penalty"]
    np.testing.assert_allclose([float(streamed), float(stored)], expected, rtol=1e-12)


def test_peak_excess_against_numpy():
    """The loss's peak term, Σ_j max(peak |τ_j| / τ_max − 1, 0)², from the scan's peaks against NumPy
    on the same run's commanded torques (Table 2's sp exceeds the limit at start-up); 0 for a limit
    the run never reaches."""
    config, params = legjax.configure("sp", T=2.5)
    key = jax.random.PRNGKey(3)
    tau = np.abs(np.asarray(legjax.rollout(config, params, key).tau))
    expected = sum(max(tau[:-1, j].max() / 200 - 1, 0) ** 2 for j in (0, 1))
    assert expected > 1.0
    m = legjax.rollout_metrics(config, params, key)
    assert float(peak_excess(m, params.torque_limit)) == pytest.approx(expected, rel=1e-12)
    assert float(peak_excess(m, jnp.asarray(1.01 * tau.max()))) == 0.0


# Horizons short enough that no sample crosses the |sin θ1| = s_min mask edge under small changes.
FD_CASES = [("mpc", 1.0, None), ("smc", 1.0, None), ("ladrc", 1.0, None), ("ladrc4", 0.25, 0.1), ("sp", 0.25, 0.1)]


@pytest.mark.parametrize("scheme,T,delay", FD_CASES)
def test_gradient_matches_central_differences(scheme, T, delay):
    """Exact gradients of the tuning loss against central differences in float64."""
    options = TuneOptions(scheme, T=T, short_T=T, delay=delay, batch=2)
    config, params = options.setup(T)
    space = options.space()
    keys = keys_of(options.train_seeds)
    norm = normalisers(config, params, keys)
    phi = space.encode(params.gains) + 0.05 * jnp.arange(len(space.labels), dtype=jnp.float64) / len(space.labels)
    # Forward mode for every scheme; reverse mode as well where the step is richest (sp: LESO,
    # sensor, delay lines, predictor, saturated force loop), compiled once only there. Reverse mode
    # is make_objective's default: the delay lines' history adjoint (tests/test_delay.py has both).
    modes = ("forward", "reverse") if scheme == "sp" else ("forward",)
    objectives = {mode: make_objective(config, params, space, keys, Weights(), norm, mode) for mode in modes}
    grads = {mode: np.asarray(objective(phi)[0]) for mode, objective in objectives.items()}
    if "reverse" in grads:
        assert objectives["reverse"].gradient_config.delay_adjoint == "history"
        np.testing.assert_allclose(grads["reverse"], grads["forward"], rtol=1e-9, atol=1e-12)

    def loss(p):  # the loss value the objective reports beside its gradient (no derivative involved)
        return float(objectives["forward"](p)[1]["loss"])

    h = 1e-6
    fd = np.array([(loss(phi.at[i].add(h)) - loss(phi.at[i].add(-h))) / (2 * h) for i in range(phi.shape[0])])
    np.testing.assert_allclose(grads["forward"], fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))
    assert np.all(grads["forward"] != 0.0)


def test_peak_term_gradient_matches_central_differences():
    """The loss with the commanded torque's peak term (w_p = 1) under a 50 N·m limit that Table 2's
    smc exceeds: the objective's loss is the w_p = 0 loss plus P_peak of every rollout, and its
    exact gradient matches central differences."""
    options = TuneOptions("smc", T=1.0, short_T=1.0, batch=2, saturation=50.0)
    config, params = options.setup(1.0)
    space = options.space()
    keys = keys_of(options.train_seeds)
    norm = normalisers(config, params, keys)
    phi = space.encode(params.gains) + 0.05 * jnp.arange(len(space.labels), dtype=jnp.float64) / len(space.labels)
    with_peak = make_objective(config, params, space, keys, Weights(peak=1.0), norm, "forward")
    grad, aux = with_peak(phi)
    # the same loss from the batch's metrics (the program `normalisers` compiled), its peak term apart
    m = batch_metrics_jit(config, params._replace(gains=space.decode(phi, params.gains)), keys)
    peak = np.asarray(peak_excess(m, params.torque_limit))
    assert np.all(~np.asarray(m["diverged"])) and np.all(peak > 1e-3)
    by_hand = np.mean(np.asarray(loss_from_metrics(m, Weights(), norm)) + peak)
    assert float(aux["loss"]) == pytest.approx(by_hand, rel=1e-12)

    def loss(p):
        return float(with_peak(p)[1]["loss"])

    h = 1e-6
    fd = np.array([(loss(phi.at[i].add(h)) - loss(phi.at[i].add(-h))) / (2 * h) for i in range(phi.shape[0])])
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))


def _loss_by_hand(config, params, seeds, gains, baseline) -> float:
    """The tuning loss as tuning/objective.py defines it, computed here in NumPy from stored
    trajectories (no metrics.py, no objective.py): the mean over the rollouts of
    ISE_θ1/ISE_θ1⁰ + ISE_f/ISE_f⁰ + P_τ (weights 1), ISE_f weighted by the smoothstep of |sin θ1|
    over [s_min/2, 3 s_min/2] (regular_set.regular_weight), P_τ = Σ_k Σ_j max(|τ_j| − τ_max, 0)²/τ_max²·dt,
    left rectangle sums over k < n − 1, and ⁰ the batch's mean under `baseline`."""

    def terms(g):
        rows = []
        for seed in seeds:
            traj = legjax.rollout(config, params._replace(gains=g), jax.random.PRNGKey(seed))
            assert not bool(traj.diverged)
            theta1 = np.asarray(traj.theta[:, 0])
            e1 = np.asarray(traj.theta_ref[:, 0]) - theta1
            e_f = np.asarray(traj.f_ref) - np.asarray(traj.f)
            x = np.clip((np.abs(np.sin(theta1)) - 0.5 * config.s_min) / config.s_min, 0.0, 1.0)
            limit = float(params.torque_limit)
            excess = np.maximum(np.abs(np.asarray(traj.tau)) - limit, 0.0) / limit
            rows.append([np.sum(e1[:-1] ** 2), np.sum((x * x * (3 - 2 * x) * e_f**2)[:-1]), np.sum(excess[:-1] ** 2)])
        return np.asarray(rows) * config.dt

    norm = terms(baseline).mean(axis=0)
    t = terms(gains)
    return float(np.mean(t[:, 0] / norm[0] + t[:, 1] / norm[1] + t[:, 2]))


def test_tuning_lowers_the_loss_and_is_deterministic():
    options = TuneOptions("smc", T=3.0, short_T=1.0, steps=6, short_steps=2, batch=2, test=2)
    results = []
    for _ in range(2):
        tuner = Tuner(options)
        state, opt = tuner.initial()
        while not tuner.done(state):
            state, opt, _ = tuner.step(state, opt)
        results.append(state)
    a, b = results
    np.testing.assert_array_equal(a.best_phi, b.best_phi)
    # The full-horizon losses the tuner reports, against the loss computed by hand at the same gains:
    # the first full-horizon step's (the short stage has moved them off Table 2) and the best point's.
    config, params = options.setup(options.T)
    table2 = params.gains
    row = a.history[options.short_steps]
    assert row["T"] == options.T
    kp, kf, delta = [row["gain_Kp1"], row["gain_Kp2"]], row["gain_Kf"], row["gain_Delta"]
    moved = legjax.SMCGains(Kp=jnp.asarray(kp), Kf=jnp.asarray(kf), Delta=jnp.asarray(delta))
    assert not np.allclose(np.asarray(moved.Kp), np.asarray(table2.Kp), rtol=1e-3)
    assert row["loss"] == pytest.approx(_loss_by_hand(config, params, options.train_seeds, moved, table2), rel=1e-9)
    best = tuner.space.decode(jnp.asarray(a.best_phi), table2)
    by_hand = _loss_by_hand(config, params, options.train_seeds, best, table2)
    assert a.best_loss == pytest.approx(by_hand, rel=1e-9)
    # Tuning lowered it: against Table 2's loss, also by hand (the two ratios are 1 by construction,
    # plus Table 2's torque penalty).
    assert by_hand < 0.95 * _loss_by_hand(config, params, options.train_seeds, table2, table2)


def _tune(tmp_path, name, *extra):
    out = tmp_path / name
    argv = ["--scheme", "smc", "--T", "2", "--short-T", "1", "--steps", "5", "--short-steps", "2", "--batch", "2",
            "--test", "2", "--checkpoint-every", "1", "--starts", "3", "--keep", "2", "--population-steps", "2",
            "--quiet", "--out", str(out), *extra]  # fmt: skip
    return main(argv), out


def test_cli_outputs_interrupt_and_resume(tmp_path, capsys, monkeypatch):
    rc, full = _tune(tmp_path, "full")
    assert rc == 0
    table = capsys.readouterr().out
    assert "held-out evaluation over 2 seeds" in table and "ise_theta1" in table
    for name in ("run.json", "gains.json", "history.csv", "heldout.csv", "heldout_conditions.csv", "before_after.png", "loss.png"):
        assert (full / name).is_file(), name
    assert "held-out conditions" in table and "±20% mismatch" in table and "lowpass force sensor" in table
    gains = json.loads((full / "gains.json").read_text())
    assert gains["scheme"] == "smc" and set(gains["gains"]) == {"Kp", "Kf", "Delta", "Ki"} and gains["gains"]["Ki"] == 0.0
    assert gains["train_seeds"] == [0, 1] and gains["test_seeds"] == [500, 501]
    # The training losses gains.json reports, against the loss computed by hand from trajectories at
    # the tuned gains and at Table 2 (the run's training seeds, T = 2 s).
    config, params = TuneOptions("smc", T=2.0).setup(2.0)
    tuned = legjax.gains_from_dict("smc", gains["gains"])
    baseline = legjax.gains_from_dict("smc", gains["baseline_gains"])
    seeds = gains["train_seeds"]
    assert gains["loss"]["train_best"] == pytest.approx(_loss_by_hand(config, params, seeds, tuned, baseline), rel=1e-9)
    assert gains["loss"]["train_baseline"] == pytest.approx(_loss_by_hand(config, params, seeds, baseline, baseline), rel=1e-9)
    assert gains["loss"]["train_best"] <= gains["loss"]["train_baseline"]
    assert gains["command"].startswith("python -m legjax.tune --scheme smc")
    assert len((full / "history.csv").read_text().strip().splitlines()) == 6
    assert len(ckpt.checkpoints(full)) == ckpt.KEEP

    # Interrupt the same run at its fourth step, then resume it: the result is the same to the bit.
    calls = {"n": 0}
    original = Tuner.step

    def interrupting(self, state, opt_state):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return original(self, state, opt_state)

    monkeypatch.setattr(Tuner, "step", interrupting)
    rc, part = _tune(tmp_path, "part", "--no-conditions")
    assert rc == 130
    assert "continue with --resume" in capsys.readouterr().err
    assert not (part / "gains.json").exists()
    monkeypatch.setattr(Tuner, "step", original)
    # The newest checkpoint is corrupt: resume falls back to the one before and keeps the bad file.
    newest = ckpt.checkpoints(part)[-1]
    newest.write_text('{"format": "legjax-tune-checkpoint/1", "step": ')
    assert main(["--resume", str(part), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"skipping unreadable checkpoint {newest.name}" in err
    resumed = json.loads((part / "gains.json").read_text())
    assert resumed["gains"] == gains["gains"]
    assert (part / "history.csv").read_text() .count("\n") == (full / "history.csv").read_text().count("\n")


def test_tuned_gains_replay_in_simulate(tmp_path, capsys):
    rc, out = _tune(tmp_path, "run", "--no-conditions", "--profile")
    assert rc == 0
    assert not (out / "heldout_conditions.csv").exists() and json.loads((out / "gains.json").read_text())["heldout_conditions"] is None
    # --profile: every phase of the run, inside its whole time, and each program compiled in one of
    # them (which programs compile here depends on what this test process compiled before).
    profile = json.loads((out / "profile.json").read_text())
    phases = [p["phase"] for p in profile["phases"]]
    assert phases[0] == "set-up" and "held-out (start and tuned)" in phases and phases[-1] == "figures"
    assert any(p.startswith("steps at T = ") for p in phases)
    assert 0 < sum(p["seconds"] for p in profile["phases"]) <= profile["total_s"]
    assert {p["phase"] for p in profile["programs"]} <= set(phases) | {"(outside a phase)"}
    assert "whole run" in capsys.readouterr().err
    from legjax.simulate import main as simulate

    assert simulate(["--scheme", "smc", "--T", "2", "--gains", str(out / "gains.json")]) == 0
    replay = json.loads(capsys.readouterr().out)
    tuned = json.loads((out / "gains.json").read_text())["gains"]
    assert replay["ise_theta1"] == legjax.run("smc", T=2.0, gains=tuned).metrics["ise_theta1"]


BAD = [
    (["--scheme", "smc", "--tune", "Kp,Ki"], "unknown tunable(s) ['Ki']"),
    (["--scheme", "smc", "--bound", "Kf=1:100"], "exclude the starting value 140.0"),
    (["--scheme", "smc", "--bound", "Kf"], "must read NAME=LO:HI"),
    (["--scheme", "smc", "--lr", "0"], "lr=0.0 must be a positive number"),
    (["--scheme", "smc", "--lr", "-1"], "lr=-1.0"),
    (["--scheme", "smc", "--batch", "0"], "batch=0"),
    (["--scheme", "smc", "--steps", "10", "--short-steps", "10"], "short_steps=10"),
    (["--scheme", "smc", "--weights", "1,1"], "three to five comma-separated numbers"),
    (["--scheme", "smc", "--mode", "sideways"], "invalid choice: 'sideways'"),
    (["--resume", "nowhere"], "is not a directory"),
    (["--tune", "Kf"], "required: --scheme"),
    (["--scheme", "smc", "--starts", "1", "--keep", "2"], "--keep shape the population search, which --starts 1 turns off"),
    (["--scheme", "smc", "--aggregate", "cvar:2"], "aggregate 'cvar:2' must be 'mean' or 'cvar:α'"),
    (["--scheme", "smc", "--force-bandwidth", "100"], "force_bandwidth=100.0 applies only to force_sensor='lowpass'"),
    (["--scheme", "sp", "--mismatch", "0.3"], "mismatch=0.3 must be in [0, 0.2381)"),
    (["--scheme", "smc", "--order", "3"], "order=3 applies only to the LADRC schemes"),
    (["--scheme", "smc", "--delay-mismatch", "0.1"], "only ladrc, ladrc4 and sp have a sensor delay"),
    (["--scheme", "rhmpc", "--mode", "forward"], "mode='forward' cannot differentiate rhmpc's QPs"),
    (["--scheme", "sp", "--inner-first", "on", "--start", "gains.json"], "--inner-first on tunes the start itself; give it or --start, not both"),
    (["--scheme", "smc", "--inner-first", "on"], "inner_first tunes a cascade's inner loop; scheme 'smc' is not one of"),
    (["--scheme", "mpc", "--reference-feedforward", "on"], "reference_feedforward applies only to the LADRC schemes"),
    (["--scheme", "rhmpc", "--tune", "Kf"], "unknown tunable(s) ['Kf'] for scheme 'rhmpc'"),
    (["--scheme", "smc", "--force-sensor", "delay", "--bound", "Kf=0.01:200", "--starts", "1", "--T", "0.5", "--short-T", "0.5",
      "--short-steps", "0", "--batch", "2"], "diverge on every one of the 2 training rollouts"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m legjax.tune: error: ") and message in err[0]
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_overwrite_and_foreign_resume(tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["--scheme", "smc", "--out", str(out)]) == 2
    assert "is not empty; pass --force" in capsys.readouterr().err
    assert main(["--resume", str(out)]) == 2
    assert "holds no readable run.json" in capsys.readouterr().err
    (out / "run.json").write_text('{"format": "something-else"}')
    assert main(["--resume", str(out)]) == 2
    assert "is not a legjax tuning run" in capsys.readouterr().err
    assert main(["--resume", str(out), "--lr", "0.1"]) == 2
    assert "--resume takes the run's options" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "run.json"]
    assert (out / "notes.txt").read_text() == "mine"


def _stub_tuner(script):
    """A Tuner whose objective replays `script`: a list of (gradient, loss, diverged) per call."""
    tuner = Tuner(TuneOptions("smc", T=2.0, short_T=1.0, steps=len(script), short_steps=0, lr=0.1))
    calls = iter(script)

    def objective(phi):
        g, loss, diverged = next(calls)  # diverged: a count (the first rollouts) or a mask over the batch of 4
        mask = np.arange(4) < diverged if isinstance(diverged, int) else np.asarray(diverged, dtype=bool)
        aux = {"loss": jnp.asarray(loss), "ise_theta1": jnp.asarray(loss), "ise_f": jnp.asarray(0.0),
               "torque_penalty": jnp.asarray(0.0), "diverged": jnp.asarray(int(mask.sum())), "diverged_mask": jnp.asarray(mask)}  # fmt: skip
        return jnp.full(phi.shape, g), aux

    tuner._objectives = {0: objective, 1: objective}
    return tuner


def test_a_step_into_divergence_is_rejected_and_later_steps_halved():
    tuner = _stub_tuner([(1.0, 2.0, 0), (1.0, 1.5, 1), (1.0, 1.4, 0)])
    state, opt = tuner.initial()
    start = state.phi.copy()
    state, opt, row = tuner.step(state, opt)
    moved = state.phi.copy()
    assert row["status"] == "ok" and np.all(moved < start)  # a positive gradient lowers every log-gain
    state, opt, row = tuner.step(state, opt)  # the point `moved` made a rollout diverge
    assert row["status"] == "rejected" and row["diverged"] == 1
    np.testing.assert_array_equal(state.phi, start)  # back to the last accepted gains
    assert state.scale == 0.5
    state, opt, row = tuner.step(state, opt)
    assert row["status"] == "ok"
    step = start - state.phi
    # Adam's step for a constant gradient is the learning rate: here the scheduled rate times 0.5.
    np.testing.assert_allclose(step, row["lr"], rtol=1e-6)
    np.testing.assert_allclose(row["lr"], 0.5 * 0.1 * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi / 3))), rtol=1e-12)


def test_a_step_that_swaps_which_rollout_diverges_is_rejected():
    """Diverged rollouts are out of the loss, so the count alone would let a step trade one diverged
    rollout for another at no cost; the mask is compared instead."""
    first, second = (True, False, False, False), (False, True, False, False)
    tuner = _stub_tuner([(1.0, 2.0, first), (1.0, 1.5, second), (1.0, 1.4, first)])
    state, opt = tuner.initial()
    state, opt, row = tuner.step(state, opt)
    assert row["status"] == "ok"
    state, opt, row = tuner.step(state, opt)
    assert row["status"] == "rejected" and row["diverged"] == 1
    state, opt, row = tuner.step(state, opt)
    assert row["status"] == "ok"


def test_the_best_point_has_the_fewest_diverged_rollouts_then_the_lowest_loss():
    tuner = _stub_tuner([(1.0, 1.0, 1), (1.0, 1.2, 0), (1.0, 1.1, 0)])
    state, opt = tuner.initial()
    for _ in range(3):
        state, opt, _ = tuner.step(state, opt)
    assert state.best_step == 2 and state.best_loss == 1.1 and state.best_diverged == 0


def test_a_non_finite_gradient_changes_nothing():
    tuner = _stub_tuner([(float("nan"), 2.0, 0), (1.0, 1.9, 0)])
    state, opt = tuner.initial()
    start = state.phi.copy()
    state, opt, row = tuner.step(state, opt)
    assert row["status"] == "skipped"
    np.testing.assert_array_equal(state.phi, start)  # optax.apply_if_finite kept the update at zero
    state, opt, row = tuner.step(state, opt)
    assert row["status"] == "ok" and np.all(state.phi < start)


def test_training_under_plant_mismatch_draws_each_rollouts_plant_as_a_study_does():
    """--mismatch m: training rollout i runs the true plant p0 · U(1 − m, 1 + m) drawn from its own
    key's plant stream (the draw of legjax.studies), the controllers keep p0; the loss sees it."""
    from legjax.disturbance import PLANT_STREAM
    from legjax.tuning.objective import PlantBatch

    nominal = Tuner(TuneOptions("smc", T=1.0, short_T=1.0, batch=3, steps=2, short_steps=0))
    mismatched = Tuner(TuneOptions("smc", T=1.0, short_T=1.0, batch=3, steps=2, short_steps=0, mismatch=0.2))
    batch = mismatched.train_keys
    assert isinstance(batch, PlantBatch)
    np.testing.assert_array_equal(np.asarray(batch.keys), np.asarray(nominal.train_keys))
    p0 = np.asarray(nominal.params.plant.p)
    ratio = np.asarray(batch.p) / p0
    assert ratio.shape == (3, 5) and np.all(np.abs(ratio - 1.0) <= 0.2) and np.all(np.abs(ratio - 1.0) > 1e-6)
    # The draw, made here by hand: U(0.8, 1.2) per entry from each key's plant stream, as a study's sample i draws it.
    for i, key in enumerate(np.asarray(batch.keys)):
        u = jax.random.uniform(jax.random.fold_in(key, PLANT_STREAM), p0.shape, dtype=p0.dtype, minval=0.8, maxval=1.2)
        np.testing.assert_array_equal(np.asarray(batch.p)[i], p0 * np.asarray(u))
    assert np.asarray(mismatched.params.plant.p).tolist() == p0.tolist()  # the controllers' model is nominal
    # Rollout 0's metrics are those of a plain rollout on its true plant.
    config, params = nominal.options.setup(1.0)
    expected = legjax.rollout_metrics(config, params._replace(plant=params.plant._replace(p=batch.p[0])), batch.keys[0])["ise_theta1"]
    mismatched.objective(1)  # evaluates the Table 2 baseline on each stage's training batch
    nominal.objective(1)
    got = float(mismatched.baseline_metrics[1]["ise_theta1"][0])
    assert got == pytest.approx(float(expected), rel=1e-12)
    assert got != pytest.approx(float(nominal.baseline_metrics[1]["ise_theta1"][0]), rel=1e-6)
    with pytest.raises(ValueError, match=r"mismatch=0.3 must be in \[0, 0.2381\)"):
        TuneOptions("smc", mismatch=0.3).check()


def test_chunked_metrics_are_the_whole_batchs():
    """The evaluation's chunked calls (one program for every batch size) give each rollout the
    metrics of one call over the whole batch, the padded tail dropped: to round-off, since XLA's
    vectorised code for another batch width may differ in the last bits (a loop that is unstable
    by construction, as Table 2's K_f = 140 under the lowpass sensor, amplifies those)."""
    from legjax.scenarios import draw_batch, family
    from legjax.tuning.objective import ScenarioBatch, chunked_batch_metrics

    fam = family("realistic", force_sensor="ideal")
    config, params = legjax.configure("sp", T=3.0, scenario=fam, predictor="model")
    keys = keys_of(list(range(5)))
    batch = ScenarioBatch(keys, draw_batch(fam, keys))
    whole = batch_metrics_jit(config, params, batch)
    chunked = chunked_batch_metrics(config, params, batch, chunk=2)  # 2 + 2 + (1 + 1 padding)
    assert set(whole) == set(chunked)
    assert not np.any(np.asarray(whole["diverged"]))
    for name in ("ise_theta1", "ise_f", "peak_tau1"):
        assert chunked[name].shape == (5,)
        np.testing.assert_allclose(np.asarray(chunked[name]), np.asarray(whole[name]), rtol=1e-9, err_msg=name)
    # The padding is dropped, not averaged in: the last rollout's own value, not its copy's neighbour's.
    assert float(chunked["ise_theta1"][4]) != float(chunked["ise_theta1"][3])


def test_the_inner_stage_tunes_smc_on_the_cascades_scenarios_and_loss():
    """--inner-first's first stage: smc alone on the same family, training batch, loss, force sensing
    and force law, the torque limit on, and none of the cascade's own options."""
    sp = TuneOptions.recommended("sp", bounds=(("Kf", 0.5, 8.0), ("omega_o", 1.0, 50.0)))
    assert sp.inner_first and sp.reference_feedforward
    inner = sp.inner_options()
    inner.check()
    same = ("scenario", "knobs", "seed", "batch", "weights", "force_sensor", "force_law", "steps", "short_steps", "patience", "starts", "T")
    assert all(getattr(inner, name) == getattr(sp, name) for name in same)
    assert (inner.scheme, inner.saturation, inner.start, inner.inner_first, inner.adversary) == ("smc", True, None, False, False)
    # The cascade differentiates in reverse mode (its delay lines' history adjoint), the SMC alone,
    # which has no delay line, in forward mode.
    assert (sp.mode, inner.mode) == ("reverse", "forward")
    assert inner.bounds == (("Kf", 0.5, 8.0),)  # the SMC's bounds only
    assert Tuner(inner).space.labels == ["Kp1", "Kp2", "Kf", "Delta", "Ki"]
    # --tune keeps its SMC part; without one, or with a start of the user's own, there is no first stage.
    assert TuneOptions.recommended("sp", tune=("omega_o", "Kp")).inner_options().tune == ("Kp",)
    assert sp.inner_stage and not TuneOptions.recommended("sp", tune=("omega_o",)).inner_stage
    assert not TuneOptions.recommended("sp", start="gains.json").inner_stage
    # The torque limit is the cascade's own: on for sp, off for ladrc unless asked.
    assert TuneOptions("ladrc", inner_first=True).inner_options().saturation is False
    assert TuneOptions("ladrc", inner_first=True, saturation=150.0).inner_options().saturation == 150.0


def test_inner_first_tunes_smc_then_starts_the_cascade_from_it(tmp_path, capsys):
    out = tmp_path / "cascade"
    argv = ["--scheme", "ladrc", "--inner-first", "on", "--T", "0.5", "--short-T", "0.5", "--steps", "2", "--short-steps", "0",
            "--batch", "1", "--test", "1", "--starts", "1", "--no-conditions", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    inner = json.loads((out / "smc" / "gains.json").read_text())
    assert inner["scheme"] == "smc" and inner["steps_run"] == 2 and (out / "smc" / "history.csv").is_file()
    run = json.loads((out / "gains.json").read_text())
    assert run["options"]["start"] == run["options"]["baseline_smc"] == str(out / "smc" / "gains.json")
    # The cascade's first step is taken at the inner loop's tuned gains (one start: no population).
    first = next(csv.DictReader((out / "history.csv").open()))
    for label, value in (("Kp1", inner["gains"]["Kp"][0]), ("Kp2", inner["gains"]["Kp"][1]), ("Delta", inner["gains"]["Delta"])):
        assert float(first[f"gain_{label}"]) == pytest.approx(value, rel=1e-12), label
    assert inner["gains"]["Kp"] != legjax.gains_to_dict(legjax.table2_gains("smc"))["Kp"]  # the inner stage moved them
