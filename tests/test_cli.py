"""`python -m legjax.simulate`: outputs, replay of a gains file, and bad input (exit 2, one line)."""

import argparse
import importlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import legjax
from legjax._cli import FLOAT64_NOTICE, parse_saturation
from legjax.io import NPZ_FIELDS
from legjax.simulate import main

ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "legjax.simulate", *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)


def test_cli_writes_npz_plot_and_metrics(tmp_path):
    proc = _cli("--scheme", "sp", "--T", "4", "--seed", "3", "--out", "run.npz", "--plot", "run.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert [line for line in proc.stderr.splitlines() if "float64" in line] == [FLOAT64_NOTICE]  # said once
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
    reference = tmp_path.parent / f"{tmp_path.name}-opened"  # a file made as open() makes it, outside the output directory
    reference.write_text("")
    assert (tmp_path / "run.png").stat().st_mode & 0o777 == reference.stat().st_mode & 0o777  # as if opened normally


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
    (["--scheme", "mpc", "--force-reference", "matched"], "force_reference='matched' applies only to the schemes with an SMC"),
    ([], "the following arguments are required: --scheme"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) or "empty" for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, lines  # the error alone: no float64 notice before it
    assert lines[0].startswith("python -m legjax.simulate: error: ")
    assert message in lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_bad_gains_file_in_a_real_process(tmp_path):
    (tmp_path / "g.json").write_text('{"Kp": [5, 2], "Kf": 140}')
    (tmp_path / "keep.npz").write_bytes(b"user data")
    proc = _cli("--scheme", "smc", "--gains", "g.json", "--out", "keep.npz", cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "python -m legjax.simulate: error: missing gain(s) ['Delta'] for scheme 'smc'; a gains file gives all of ['Kp', 'Kf', 'Delta', 'Ki']"
    )
    assert (tmp_path / "keep.npz").read_bytes() == b"user data"


def _main_of(module: str):
    """The `main` of a command: a module of legjax, or a script of tuning/ (run as a file)."""
    if not module.startswith("tuning/"):
        return importlib.import_module(module).main
    path = Path(__file__).resolve().parent.parent / module
    spec = importlib.util.spec_from_file_location(path.stem, path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script.main


# Every command line, and bad input for it: refused by argparse, and refused by the checks after it.
ENTRY_POINTS = {
    "legjax.simulate": ("python -m legjax.simulate", [["--scheme", "smc", "--saturation", "lots"], ["--scheme", "smc", "--delay", "1"]]),
    "legjax.mc": ("python -m legjax.mc", [["--scheme", "smc", "--n", "x"], ["--scheme", "smc", "--n", "0"]]),
    "legjax.tune": ("python -m legjax.tune", [["--scheme", "smc", "--mode", "sideways"], ["--scheme", "smc", "--steps", "0"]]),
    "legjax.margins": ("python -m legjax.margins", [["--scheme", "smc", "--force", "x"], ["--scheme", "ladrc", "--operating-point", "3.14159"],
                                                    ["--scheme", "mpc", "--break-at", "command"], ["--scheme", "sp", "--predictor-delay", "-1"]]),
    "legjax.bench.__main__": ("python -m legjax.bench", [["--slow"], ["--json", "bench.csv"]]),
    "legjax.bench.qp_solvers": ("python -m legjax.bench.qp_solvers", [["--T", "x"], ["--T", "-1"], ["--repeats", "0"]]),
    "legjax.bench.threshold": ("python -m legjax.bench.threshold", [["--what"], ["--thresholds", "x"], ["--json", "t.txt"]]),
    "tuning/compare_optimizers.py": ("python tuning/compare_optimizers.py", [["--seeds", "x"], ["--schemes", "pid"], ["--jobs", "0"]]),
    "tuning/gradient_cost.py": ("python tuning/gradient_cost.py", [["--scheme", "pid"], ["--repeats", "0"], ["--tune", "nothing"]]),
    "tuning/polish_lbfgs.py": ("python tuning/polish_lbfgs.py", [["--iterations", "x"], ["--gains", "nowhere.json"]]),
}  # fmt: skip
BAD_EVERYWHERE = [(module, argv) for module, (_, cases) in ENTRY_POINTS.items() for argv in cases]


@pytest.mark.parametrize("module,argv", BAD_EVERYWHERE, ids=[f"{m} {' '.join(a)}" for m, a in BAD_EVERYWHERE])
def test_every_command_refuses_bad_input_with_one_line(tmp_path, capsys, monkeypatch, module, argv):
    """Exit status 2 and exactly one line on stderr, the error: no float64 notice, no usage block,
    no traceback, nothing on stdout, nothing written."""
    monkeypatch.chdir(tmp_path)
    main = _main_of(module)
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{ENTRY_POINTS[module][0]}: error: "), captured.err
    assert captured.out == ""
    assert list(tmp_path.iterdir()) == []


def test_tune_refusing_a_start_that_always_diverges_is_one_line_too(tmp_path, capsys, monkeypatch):
    """The last check of tune's input needs the baseline's rollouts (every training rollout
    diverges): the float64 notice and the tuner's note on the force sensor's K_f bound, which
    used to come first, wait for the work."""
    from legjax.tune import main as tune

    monkeypatch.chdir(tmp_path)
    argv = ["--scheme", "smc", "--force-sensor", "delay", "--bound", "Kf=0.01:200", "--starts", "1", "--T", "0.5", "--short-T", "0.5",
            "--short-steps", "0", "--batch", "2"]  # fmt: skip
    assert tune(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "diverge on every one of the 2 training rollouts" in lines[0], lines
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text,value", [("200", 200.0), ("1e3", 1000.0), ("none", False), ("None", False), ("default", None), ("-3", -3.0)])
def test_parse_saturation_gives_what_configure_takes(text, value):
    """A limit (checked by configure: -3 is refused there, by name), False for none, None for the scheme's default."""
    parsed = parse_saturation(text)
    assert parsed == value and type(parsed) is type(value)


def test_parsed_saturation_goes_to_configure_as_it_is():
    assert legjax.configure("sp", saturation=parse_saturation("none"))[0].saturation is False
    config, params = legjax.configure("sp", saturation=parse_saturation("default"))
    assert config.saturation is True and float(params.torque_limit) == 200.0  # sp's default
    config, params = legjax.configure("smc", saturation=parse_saturation("150"))
    assert config.saturation is True and float(params.torque_limit) == 150.0
    assert legjax.configure("smc", saturation=parse_saturation("default"))[0].saturation is False  # smc's default
    with pytest.raises(argparse.ArgumentTypeError, match="'lots' is not a number, 'none' or 'default'"):
        parse_saturation("lots")
