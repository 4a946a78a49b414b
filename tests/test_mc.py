"""Monte Carlo studies: sample definition, sharding over devices, summaries and bad input."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import legjax
from legjax.disturbance import draw
from legjax.mc import main
from legjax.studies import Study, parse_grid, run_study, summarise
from legjax.studies.draws import mismatch_limit, perturbed_plants, sample_inputs


def test_parse_grid():
    assert parse_grid("0:3:0.25") == tuple(0.25 * i for i in range(13))
    assert parse_grid("0.5,1,2") == (0.5, 1.0, 2.0)
    assert parse_grid("2") == (2.0,)
    with pytest.raises(ValueError, match="reversed"):
        parse_grid("3:1:0.5")
    with pytest.raises(ValueError, match="step must be > 0"):
        parse_grid("0:1:0")
    with pytest.raises(ValueError, match="is empty"):
        parse_grid(",")
    with pytest.raises(ValueError, match="START:STOP:STEP"):
        parse_grid("a:b")


def test_disturbance_and_plant_mismatch_draw_from_independent_streams():
    """No hold interval's disturbance is a function of the sample's mismatch factors: every row of the
    uniform table differs from the factors' underlying U(−1, 1) draws, in every joint (the streams
    once shared a tag, and hold interval 1 then equalled (factor − 1)/m of p1, p2)."""
    config, params = legjax.configure("smc", disturbance="uniform", T=30.0)
    m = 0.2
    study = Study(config=config, params=params, n=16, seed=3, mismatch=m)
    keys, p_true = sample_inputs(study, jnp.arange(16))
    unit = (np.asarray(p_true) / np.asarray(params.plant.p) - 1.0) / m  # the factors' U(−1, 1) draws
    for key, u in zip(keys, unit):
        table = np.asarray(draw("uniform", params.disturbance, key, config.n_draws))
        assert table.shape == (config.n_draws, 2) and config.n_draws == 301
        # No table entry equals any of the factor draws (to far more than round-off).
        assert np.min(np.abs(table.reshape(-1, 1) - u.reshape(1, -1))) > 1e-9


def test_mismatch_limit_keeps_every_perturbed_leg_valid():
    """Below mismatch_limit every draw keeps p1 + p2 > 2·p3 (M_L > 0 for all θ); at the worst corner
    of a larger m it fails, and Study refuses such an m by name."""
    p0 = np.asarray(legjax.default_params(legjax.Config("smc")).plant.p)
    limit = mismatch_limit(p0)
    assert limit == pytest.approx((3.25 - 2.0) / (3.25 + 2.0), rel=1e-15)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(11), i))(jnp.arange(20000))
    p = np.asarray(perturbed_plants(keys, jnp.asarray(p0), 0.999 * limit))
    margin = p[:, 0] + p[:, 1] - 2.0 * p[:, 2]
    assert np.all(margin > 0.0) and margin.min() < 0.1  # valid, and the draws come near the edge (nominal 1.25)
    m = 1.01 * limit  # the worst corner: p1, p2 low, p3 high
    assert p0[0] * (1 - m) + p0[1] * (1 - m) - 2.0 * p0[2] * (1 + m) < 0.0
    config, params = legjax.configure("smc")
    with pytest.raises(ValueError, match=r"mismatch=0.25 must be in \[0, 0.2381\).*M_L vanishes"):
        Study(config, params, n=4, mismatch=0.25)


def test_study_samples_are_the_rollouts_they_name():
    """Each sample equals a separate rollout with its key, its scaled true plant and its delay."""
    config, params = legjax.configure("ladrc4", T=1.5, delay=0.5)
    study = Study(config, params, n=3, seed=4, mismatch=0.2, delays=(0.2, 0.5), chunk=4)
    samples = run_study(study)
    assert samples["ise_theta1"].shape == (6,)
    keys, p_true = sample_inputs(study, jax.numpy.arange(3))
    assert np.all(np.abs(np.asarray(p_true) / np.asarray(params.plant.p) - 1) <= 0.2)
    assert np.std(np.asarray(p_true)[:, 0]) > 0  # the factors differ between samples
    for j in range(6):
        i, D = samples["index"][j], samples["delay"][j]
        p = params._replace(plant=params.plant._replace(p=p_true[i]), sensor_delay=jax.numpy.asarray(D), predictor_delay=jax.numpy.asarray(D))
        m = legjax.compute_metrics(legjax.rollout(config, p, keys[i]), config.dt)
        np.testing.assert_allclose(samples["ise_theta1"][j], float(m["ise_theta1"]), rtol=1e-12)
        np.testing.assert_allclose(samples["peak_ef"][j], float(m["peak_ef"]), rtol=1e-12)


def test_summary_leaves_diverged_runs_out_and_counts_them():
    samples = {
        "delay": np.zeros(4), "index": np.arange(4), "diverged": np.array([False, True, False, False]),
        "ise_theta1": np.array([1.0, 1e9, 3.0, 2.0]), "peak_ef": np.array([0.1, 5.0, 0.3, 0.2]),
    }  # fmt: skip
    rows = {r["metric"]: r for r in summarise(samples)}
    assert rows["ise_theta1"]["divergence_rate"] == 0.25
    assert rows["ise_theta1"]["mean"] == pytest.approx(2.0) and rows["ise_theta1"]["p50"] == pytest.approx(2.0)
    assert rows["ise_theta1"]["n_not_diverged"] == 3
    assert all(np.isfinite(v) for r in rows.values() for k, v in r.items() if isinstance(v, float))


def test_summary_states_no_sentinel_as_a_statistic():
    """t_diverged is summarised over the runs that diverged (not as a mean of −1 over those that did
    not), t_onset's −1 (never lost tracking) and an empty window's NaN peak are no values."""
    samples = {
        "delay": np.zeros(4), "index": np.arange(4), "diverged": np.array([False, True, False, True]),
        "t_diverged": np.array([-1.0, 12.0, -1.0, 20.0]), "t_onset": np.array([-1.0, 3.0, 5.0, -1.0]),
        "peak_ef_settled": np.array([np.nan, 1.0, 2.0, np.nan]),
    }  # fmt: skip
    rows = {r["metric"]: r for r in summarise(samples)}
    assert rows["t_diverged"]["n_values"] == 2 and rows["t_diverged"]["mean"] == pytest.approx(16.0)
    assert rows["t_diverged"]["p5"] >= 12.0
    assert rows["t_onset"]["n_values"] == 1 and rows["t_onset"]["mean"] == 5.0  # sample 0's −1 is no onset
    assert rows["peak_ef_settled"]["n_values"] == 1 and rows["peak_ef_settled"]["max"] == 2.0
    assert all(r["n_not_diverged"] == 2 for r in rows.values())


def test_a_peak_over_an_empty_window_is_nan_not_zero():
    """A run that diverges before t_settle has no settled samples: no settled peak (None in JSON)."""
    config, params = legjax.configure("ladrc4", T=30.0)
    traj = legjax.rollout(config, params, jax.random.PRNGKey(0))
    assert bool(traj.diverged) and float(traj.t_diverged) < 29.0
    m = legjax.compute_metrics(traj, config.dt, t_settle=float(traj.t_diverged) + 0.5)
    assert np.isnan(float(m["peak_ef_settled"])) and np.isnan(float(m["t_peak_ef_settled"]))
    assert legjax.metrics_to_json(m)["peak_ef_settled"] is None
    assert float(m["peak_ef"]) > 0  # the whole-run window had samples


def test_two_host_devices_give_this_process_s_one_device_result_bit_for_bit(tmp_path):
    """Each device computes whole chunks with the one-device program, one chunk (and its own delay)
    per device per round, so the command on two host devices gives the bits of run_study on this
    process's one device: n = 5 in chunks of 2 (the last one partial) at two delays."""
    suite = os.environ["XLA_FLAGS"]  # conftest's settings; the device count is the user's to set
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": f"{suite} --xla_force_host_platform_device_count=2"}
    out = tmp_path / "two"
    cmd = [sys.executable, "-m", "legjax.mc", "--scheme", "ladrc4", "--n", "5", "--T", "1.5", "--delay", "0.2,0.5",
           "--mismatch", "0.1", "--chunk", "2", "--out", str(out), "--quiet"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads((out / "summary.json").read_text())["devices"]) == 2
    config, params = legjax.configure("ladrc4", T=1.5, delay=0.5)
    here = run_study(Study(config, params, n=5, seed=0, mismatch=0.1, delays=(0.2, 0.5), chunk=2), jax.devices()[:1])
    there = np.load(out / "samples.npz")
    assert set(there.files) == {k for k in here if not k.startswith("band_")}
    for name in there.files:
        np.testing.assert_array_equal(there[name], here[name], err_msg=name)
    for name in ("summary.csv", "bands.png", "histograms.png", "delay_margin.png"):
        assert (out / name).stat().st_size > 0


BAD = [
    (["--scheme", "sp", "--n", "0"], "n=0 must be a positive integer"),
    (["--scheme", "sp", "--mismatch", "1.0"], "mismatch=1.0 must be in [0, 0.2381)"),
    (["--scheme", "sp", "--mismatch", "0.24"], "M_L vanishes"),
    (["--scheme", "sp", "--mismatch", "-0.1"], "mismatch=-0.1"),
    (["--scheme", "sp", "--delay", "3:0:0.25"], "reversed"),
    (["--scheme", "sp", "--delay", ","], "is empty"),
    (["--scheme", "sp", "--delay", "0:40:5"], "longer than the horizon"),
    (["--scheme", "smc", "--delay", "0:1:0.5"], "no sensor or delay path"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m legjax.mc: error: ") and message in err[0]
    assert list(tmp_path.iterdir()) == []


def test_gains_file_of_another_scheme_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "g.json").write_text(json.dumps({"scheme": "smc", "gains": legjax.gains_to_dict(legjax.table2_gains("smc"))}))
    assert main(["--scheme", "sp", "--gains", "g.json"]) == 2
    assert "is for scheme 'smc', not 'sp'" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.json"]


def test_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    assert main(["--scheme", "smc", "--n", "2", "--T", "1", "--out", str(out)]) == 2
    assert "is not empty; pass --force" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["mine.txt"]


def test_bands_with_a_sample_off_the_regular_set_for_every_run_warn_nothing(tmp_path):
    """e_f is NaN off the regular set; where every run is off it at once the band has a gap, and the
    command (which prints one summary line, or none with --quiet) must not print NumPy's warning."""
    import warnings

    from legjax.studies.plots import plot_bands

    e_f = np.ones((3, 5))
    e_f[:, 2] = np.nan
    samples = {"delay": np.zeros(3), "diverged": np.zeros(3, bool), "band_e_theta1": np.zeros((3, 5)), "band_e_f": e_f}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_bands(tmp_path / "bands.png", samples, 1e-3, "test")
    assert (tmp_path / "bands.png").stat().st_size > 0


def test_bands_of_a_study_whose_every_run_diverged_warn_nothing(tmp_path):
    """All runs diverged (ladrc with a sensor delay does): the band plot says so, without
    matplotlib's empty-legend warning."""
    import warnings

    from legjax.studies.plots import plot_bands

    samples = {"delay": np.zeros(2), "diverged": np.ones(2, bool), "band_e_theta1": np.zeros((2, 5)), "band_e_f": np.zeros((2, 5))}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_bands(tmp_path / "bands.png", samples, 1e-3, "test")
    assert (tmp_path / "bands.png").stat().st_size > 0


def test_a_gains_file_runs_with_the_structure_it_was_tuned_with(tmp_path):
    """`mc --gains FILE` loads the file's values before the study is built, so it must read the
    file's structure as `configure` does for a path: a bumpless-tuned sp run with an absolute ẑ(0)
    started 1.6 rad off the leg (2 % of the realistic family diverged). An explicit option wins."""
    from legjax.mc_args import parser, study_of

    gains = legjax.gains_to_dict(legjax.table2_gains("sp", 2))
    gains.update(Ki=50.0, Tf=2.0, z0=[0.0, 0.0, 0.0])
    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"scheme": "sp", "gains": gains, "structure": {"z0_mode": "bumpless", "force_law": "integral",
                                                                              "smith_filter": True}}))  # fmt: skip
    study = study_of(parser().parse_args(["--scheme", "sp", "--gains", str(path), "--T", "3", "--n", "2"]))
    assert (study.config.z0_mode, study.config.force_law, study.config.smith_filter, study.config.order) == ("bumpless", "integral", True, 2)
    study = study_of(parser().parse_args(["--scheme", "sp", "--gains", str(path), "--T", "3", "--n", "2", "--z0-mode", "relative"]))
    assert (study.config.z0_mode, study.config.smith_filter) == ("relative", True)


def test_a_tuners_gains_file_replays_with_its_runs_predictor_and_force_sensor(tmp_path):
    """A tuner's gains.json records the run's options: `mc --gains` replays the gains with its
    predictor and force sensor (simulate shares `_cli.apply_recorded_run_options`), not the oracle
    and ideal sensing the bare command defaults to (the realistic sp, tuned with the model predictor, replayed with the
    oracle had a settled ISE θ1 of 0.0054 where its own held-out evaluation says 0.0081: another
    controller). An explicit option wins; a plain gains file keeps the defaults."""
    from legjax.mc_args import parser, study_of

    gains = legjax.gains_to_dict(legjax.table2_gains("sp", 2))
    gains.update(Kf=5.0)
    tuned = tmp_path / "gains.json"
    tuned.write_text(json.dumps({"scheme": "sp", "gains": gains,
                                 "options": {"predictor": "model", "force_sensor": "lowpass", "force_bandwidth": 150.0}}))  # fmt: skip
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps(gains))
    base = ["--scheme", "sp", "--T", "3", "--n", "2"]

    def replayed(*extra):
        c = study_of(parser().parse_args(base + list(extra))).config
        return c.predictor, c.force_sensor

    assert replayed("--gains", str(tuned)) == ("model", "lowpass")
    study = study_of(parser().parse_args(base + ["--gains", str(tuned)]))
    assert float(study.params.force_bandwidth) == 150.0
    assert replayed("--gains", str(tuned), "--predictor", "oracle", "--force-sensor", "delay") == ("oracle", "delay")
    assert replayed("--gains", str(plain)) == ("oracle", "ideal")
    assert replayed() == ("oracle", "ideal")
    # A scenario family's force sensing, or a force_sensor knob, chooses instead of the file.
    assert replayed("--gains", str(tuned), "--knob", "force_sensor=delay") == ("model", "delay")
    ideal = tmp_path / "ideal.json"
    ideal.write_text(json.dumps({"scheme": "sp", "gains": gains, "options": {"predictor": "model", "force_sensor": "ideal"}}))
    assert replayed("--gains", str(ideal), "--scenario", "realistic") == ("model", "lowpass")  # the family's sensor


def test_the_fingerprint_holds_the_build_but_not_the_device_count(monkeypatch, tmp_path):
    """Samples are the same bits on any number of devices, not under another XLA setting or jax."""
    import jaxlib

    from legjax.studies import montecarlo

    config, params = legjax.configure("smc", T=1.0)
    study = Study(config, params, n=4)
    base = os.environ.get("XLA_FLAGS", "")
    stamp = montecarlo.fingerprint(study)
    monkeypatch.setenv("XLA_FLAGS", f"{base} --xla_force_host_platform_device_count=4")
    assert montecarlo.fingerprint(study) == stamp
    monkeypatch.setenv("XLA_FLAGS", f"{base} --xla_cpu_enable_fast_math=true")
    assert montecarlo.fingerprint(study) != stamp
    flags = tmp_path / "xla_flags.txt"  # XLA_FLAGS naming a file: its flags count, as XLA reads them
    flags.write_text(f"{base} --xla_cpu_enable_fast_math=true")
    monkeypatch.setenv("XLA_FLAGS", str(flags))
    in_file = montecarlo.fingerprint(study)
    assert in_file != stamp
    flags.write_text(base)
    assert montecarlo.fingerprint(study) == stamp
    monkeypatch.setenv("XLA_FLAGS", base)
    monkeypatch.setattr(jaxlib, "__version__", "0.0.0")
    assert montecarlo.fingerprint(study) != stamp
