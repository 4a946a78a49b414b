"""`python -m legjax.simulate`: outputs, replay of a gains file, and bad input (exit 2, one line)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import legjax
from legjax.io import NPZ_FIELDS
from legjax.simulate import main

ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "legjax.simulate", *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)


def test_cli_writes_npz_plot_and_metrics(tmp_path):
    proc = _cli("--scheme", "sp", "--T", "4", "--seed", "3", "--out", "run.npz", "--plot", "run.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "float64 enabled" in proc.stderr
    printed = json.loads(proc.stdout)
    data = np.load(tmp_path / "run.npz")
    n = 4001
    shapes = {"t": (n,), "theta": (n, 2), "dtheta": (n, 2), "theta_ref": (n, 2), "f": (n,), "f_ref": (n,),
              "tau": (n, 2), "tau_applied": (n, 2), "d": (n, 2), "regular": (n,)}  # fmt: skip
    for name, shape in shapes.items():
        assert data[name].shape == shape, name
        assert data[name].dtype == (bool if name == "regular" else np.float64), name
    np.testing.assert_allclose(data["t"], np.arange(n) * 1e-3, atol=1e-12)
    assert (tmp_path / "run.png").stat().st_size > 10_000
    assert json.loads(str(data["metrics"])) == {k: v for k, v in printed.items() if k not in ("scheme", "disturbance", "seed")}
    api = legjax.run("sp", T=4.0, seed=3)
    np.testing.assert_array_equal(data["theta"], np.asarray(api.trajectory.theta))
    assert printed["ise_theta1"] == api.metrics["ise_theta1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz", "run.png"]  # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "run.png").stat().st_mode & 0o777 == 0o666 & ~umask  # as if opened normally


@pytest.mark.parametrize("scheme,disturbance", [("mpc", "step"), ("smc", "uniform"), ("ladrc", "none"), ("ladrc4", "uniform"), ("sp", "step"),
                                                ("rhmpc", "pulse")])  # fmt: skip
def test_every_scheme_runs_30_s(tmp_path, capsys, scheme, disturbance):
    out, plot = tmp_path / f"{scheme}.npz", tmp_path / f"{scheme}.pdf"
    assert main(["--scheme", scheme, "--disturbance", disturbance, "--out", str(out), "--plot", str(plot)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    data = np.load(out)
    assert data["theta"].shape == (30001, 2)
    for name in NPZ_FIELDS:
        assert np.all(np.isfinite(data[name])), name
    assert metrics["diverged"] == (scheme == "ladrc4")  # claim C4: without the predictor the delay destabilises
    assert plot.stat().st_size > 5_000
    if scheme == "rhmpc":  # the QP's bounds: nothing for the saturation to clip
        assert np.max(np.abs(data["tau"])) <= 200.0
        np.testing.assert_array_equal(data["tau"], data["tau_applied"])


def test_gains_file_replays(tmp_path, capsys):
    gains = legjax.gains_to_dict(legjax.table2_gains("ladrc"))
    gains["omega_c"] = 15.0
    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"scheme": "ladrc", "gains": gains}))
    assert main(["--scheme", "ladrc", "--T", "3", "--gains", str(path)]) == 0
    printed = json.loads(capsys.readouterr().out)
    api = legjax.run("ladrc", T=3.0, gains=gains).metrics
    baseline = legjax.run("ladrc", T=3.0).metrics
    assert printed["ise_theta1"] == api["ise_theta1"] != baseline["ise_theta1"]


BAD = [
    (["--scheme", "pid"], "invalid choice: 'pid'"),
    (["--scheme", "smc", "--dt", "0"], "dt=0.0 must be > 0"),
    (["--scheme", "smc", "--dt", "nan"], "dt=nan must be finite"),
    (["--scheme", "smc", "--T", "1.0005"], "not a whole number of steps"),
    (["--scheme", "sp", "--delay", "40"], "longer than the horizon"),
    (["--scheme", "sp", "--delay", "-1"], "delay=-1.0"),
    (["--scheme", "smc", "--delay", "1"], "no sensor or delay path"),
    (["--scheme", "smc", "--predictor", "model"], "predictor='model' applies only to scheme 'sp'"),
    (["--scheme", "smc", "--seed", "-4"], "seed=-4"),
    (["--scheme", "smc", "--seed", "x"], "invalid int value: 'x'"),
    (["--scheme", "smc", "--saturation", "-3"], "saturation=-3.0"),
    (["--scheme", "smc", "--saturation", "lots"], "'lots' is not a number"),
    (["--scheme", "smc", "--gains", "missing.json"], "does not exist"),
    (["--scheme", "smc", "--gains", "."], "does not exist or is not a file"),
    (["--scheme", "smc", "--out", "nowhere/run.npz"], "does not exist"),
    (["--scheme", "smc", "--out", "run.txt"], "must end in one of ['.npz']"),
    (["--scheme", "smc", "--plot", "run.xyz"], "must end in one of"),
    (["--scheme", "smc", "--bogus"], "unrecognized arguments: --bogus"),
    (["--scheme", "rhmpc", "--horizon", "0"], "mpc_horizon=0 must be a positive integer"),
    (["--scheme", "rhmpc", "--interval", "0.0015"], "mpc_interval=0.0015 must be a whole number (≥ 1) of steps dt=0.001"),
    (["--scheme", "rhmpc", "--saturation", "none"], "saturation=False does not apply to scheme 'rhmpc'"),
    (["--scheme", "smc", "--horizon", "5"], "mpc_horizon=5 applies only to scheme 'rhmpc'"),
    ([], "the following arguments are required: --scheme"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) or "empty" for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert lines[-1].startswith("python -m legjax.simulate: error: ")
    assert message in lines[-1]
    assert all("float64" in line for line in lines[:-1])  # at most the float64 notice before it
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_bad_gains_file_in_a_real_process(tmp_path):
    (tmp_path / "g.json").write_text('{"Kp": [5, 2], "Kf": 140}')
    (tmp_path / "keep.npz").write_bytes(b"user data")
    proc = _cli("--scheme", "smc", "--gains", "g.json", "--out", "keep.npz", cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "python -m legjax.simulate: error: missing gain(s) ['Delta'] for scheme 'smc'; a gains file gives all of ['Kp', 'Kf', 'Delta']"
    )
    assert (tmp_path / "keep.npz").read_bytes() == b"user data"
