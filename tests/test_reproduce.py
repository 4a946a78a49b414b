"""`python -m experiments.reproduce`: bad input is one line and exit status 2, before anything runs or is written."""

import json

import numpy as np
import pytest

from experiments.reproduce import fit_theta1, main, singular_crossings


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


def test_the_sinusoid_fit_recovers_a_known_lag_and_amplitude():
    """θ1 = 0.2 + 0.5·0.8 sin(t − 1.3) against θ1d = 0.5 + 0.8 sin t: amplitude ratio 0.5, lag 1.3 s,
    and a lead (negative lag) is told apart from a lag."""
    t = np.arange(10.0, 30.0, 1e-3)
    ref = 0.5 + 0.8 * np.sin(t)
    assert fit_theta1(t, 0.2 + 0.4 * np.sin(t - 1.3), ref, 1.0) == pytest.approx({"amplitude_theta1": 0.5, "lag_theta1": 1.3}, abs=1e-9)
    assert fit_theta1(t, 0.5 + 1.6 * np.sin(t + 0.4), ref, 1.0) == pytest.approx({"amplitude_theta1": 2.0, "lag_theta1": -0.4}, abs=1e-9)


def test_singular_crossings_are_where_sin_theta1d_changes_sign():
    """θ1d = 0.5 + 0.8 sin t is 0 where sin t = −0.625: t = π + asin(0.625) and 2π − asin(0.625), plus 2πk."""
    t = np.arange(0.0, 30.0 + 5e-4, 1e-3)
    crossings = singular_crossings(t, 0.5 + 0.8 * np.sin(t))
    a = np.arcsin(0.625)
    expected = sorted(x + 2 * np.pi * k for k in range(5) for x in (np.pi + a, 2 * np.pi - a) if x + 2 * np.pi * k <= 30.0)
    np.testing.assert_allclose(crossings, expected, atol=1e-6)


def test_feedback_share_reruns_a_study_whose_gains_file_changed(tmp_path):
    """A saved study is reused only for the same command and the gains the file holds now: the
    command names the gains file, not its values, so a retune behind the same path must rerun."""
    from experiments.feedback_share import _reusable

    record = tmp_path / "study.json"
    command = "python -m legjax.mc --scheme sp --gains g.json --seed 7"
    gains = {"Kp": [85.3, 54.0], "Ki": 3491.0}
    assert not _reusable(record, command, gains)
    record.write_text(json.dumps({"command": command, "options": {"gains": gains}}))
    assert _reusable(record, command, gains)
    assert not _reusable(record, command, {**gains, "Ki": 3468.0})
    assert not _reusable(record, command + " --n 16", gains)
