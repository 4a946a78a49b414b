"""`python -m experiments.reproduce`: bad input is one line and exit status 2, before anything runs or is written."""

from types import SimpleNamespace

import numpy as np
import pytest

from experiments.reproduce import main, theta1_lag


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--n", "0"], "--n 0 must be a positive integer"),
        (["--margin-n", "-3"], "--margin-n -3 must be a positive integer"),
        (["--seed", "-1"], "--seed -1 must be an integer"),
        (["--report", "REPORT.txt"], "must end in .md"),
        (["--n", "many"], "invalid int value"),
        (["--unknown"], "unrecognized arguments"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)] if "--out" not in argv else argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_skip_mc_without_saved_studies_is_refused(tmp_path, capsys):
    assert main(["--skip-mc", "--out", str(tmp_path), "--report", str(tmp_path / "R.md")]) == 2
    assert "saved studies are missing" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "results"
    target.write_text("mine")
    assert main(["--out", str(target)]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert target.read_text() == "mine"


def test_theta1_lag_recovers_a_known_delay():
    """θ1 = θ1d(t − 1.3 s) exactly: the least-squares lag is 1.3 s (its 10 ms grid contains it)."""
    t = np.arange(0, 30.001, 1e-3)
    ref = 0.5 + 0.8 * np.sin(t)
    theta1 = 0.5 + 0.8 * np.sin(t - 1.3)

    traj = SimpleNamespace(t=t, theta_ref=np.stack([ref, ref], 1), theta=np.stack([theta1, theta1], 1))
    assert theta1_lag(traj) == pytest.approx(1.3, abs=1e-9)
