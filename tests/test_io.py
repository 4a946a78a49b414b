"""Files and figures without process-wide side effects: atomic writes with open()'s mode and no
umask change, one CSV writer, one provenance helper, figures without pyplot or a backend switch."""

import csv
import os
import re
import sys

import numpy as np
import pytest

from legjax.io import atomic_path, git_commit, temporaries, write_csv, write_json, writer_tag


def _opened_mode(path) -> int:
    path.write_text("")
    return path.stat().st_mode & 0o777


@pytest.fixture
def no_umask(monkeypatch):
    """os.umask must not be called at all: reading the umask with it means setting it twice."""

    def umask(_mask):
        raise AssertionError("os.umask was called")

    monkeypatch.setattr(os, "umask", umask)


def test_an_atomic_write_has_the_mode_open_gives_and_leaves_the_umask_alone(tmp_path, no_umask):
    expected = _opened_mode(tmp_path.parent / f"{tmp_path.name}-opened")  # beside tmp_path, not in it
    write_json(tmp_path / "out.json", {"a": 1})
    assert (tmp_path / "out.json").stat().st_mode & 0o777 == expected  # not mkstemp's 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_the_temporary_file_is_beside_the_output_new_and_removed_on_failure(tmp_path, no_umask):
    (tmp_path / "out.csv").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "out.csv") as tmp:
            # .<stem>.<host>-<pid>-<8 hex digits><suffix>: whose it is, so a dead writer's can be told apart
            assert tmp.parent == tmp_path and re.fullmatch(rf"\.out\.{re.escape(writer_tag())}-[0-9a-f]{{8}}\.csv", tmp.name), tmp.name
            assert tmp.is_file() and tmp.read_bytes() == b""
            assert temporaries(tmp_path) == [tmp] == temporaries(tmp_path, writer_tag()) and temporaries(tmp_path, writer_tag(1)) == []
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert (tmp_path / "out.csv").read_text() == "old"  # the output is whole: the old one
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]


def test_write_csv_writes_a_header_and_exact_floats(tmp_path):
    rows = [
        {"metric": "ise", "value": 0.1 + 0.2, "n": 3, "p50": None},
        {"metric": "iae", "value": np.float64(1e-17), "n": 4, "p50": 2.5},
    ]
    write_csv(tmp_path / "t.csv", rows)
    text = (tmp_path / "t.csv").read_text()
    assert text.splitlines()[0] == "metric,value,n,p50"
    back = list(csv.DictReader(text.splitlines()))
    assert float(back[0]["value"]) == 0.1 + 0.2 and float(back[1]["value"]) == 1e-17  # round trip, no np.float64(...) text
    assert back[0]["p50"] == "" and back[1]["n"] == "4"
    write_csv(tmp_path / "empty.csv", [])
    assert (tmp_path / "empty.csv").read_text() == ""


def test_git_commit_names_this_checkout_and_none_outside_one(tmp_path):
    commit = git_commit()
    if commit is not None:  # a checkout (not an installed wheel) with git at hand
        assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?", commit), commit
    assert git_commit(tmp_path) is None  # pytest's temporary directories lie outside any checkout


def _trajectory(n: int = 50):
    from legjax.rollout import Trajectory

    t = np.linspace(0.0, 1.0, n)
    two = np.stack([np.sin(t), np.cos(t)], axis=1)
    return Trajectory(t=t, theta=two, dtheta=two, theta_ref=two, f=np.sin(3 * t), f_ref=np.sin(t), tau=50 * two, tau_applied=50 * two,
                      d=two, regular=np.abs(np.sin(3 * t)) > 0.2, theta1_star=t, measurement=t, diverged=np.asarray(False),
                      t_diverged=np.asarray(np.inf))  # fmt: skip


def test_figures_select_no_backend_and_import_no_pyplot(tmp_path, monkeypatch):
    """Every figure of the library through matplotlib's object API: matplotlib.use (a process-wide
    switch) is never called and pyplot (its global figure registry) never imported."""
    import matplotlib

    from legjax.plot import plot_trajectory
    from legjax.studies import plots
    from legjax.tuning.report import plot_before_after, plot_history

    def use(*args, **kwargs):
        raise AssertionError("matplotlib.use was called")

    monkeypatch.setattr(matplotlib, "use", use)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)  # `import matplotlib.pyplot` now fails
    traj = _trajectory()
    plot_trajectory(tmp_path / "run.png", traj, "a title", 200.0)
    plot_before_after(tmp_path / "before_after.png", traj, traj, 200.0, "a title")
    plot_history(tmp_path / "loss.png", [{"step": i, "loss": 2.0 / (i + 1), "T": 1.0, "status": "ok"} for i in range(3)], "loss")
    samples = {"delay": np.zeros(3), "diverged": np.zeros(3, bool), "band_e_theta1": np.ones((3, 5)), "band_e_f": np.ones((3, 5)),
               "ise_theta1": np.arange(1.0, 4.0), "peak_ef": np.arange(1.0, 4.0)}  # fmt: skip
    plots.plot_bands(tmp_path / "bands.png", samples, 1e-3, "t")
    plots.plot_histograms(tmp_path / "histograms.png", samples, "t")
    curve = {"delay": np.array([0.0, 1.0]), "divergence_rate": np.array([0.0, 0.5]), "median_ise_theta1": np.array([1.0, 2.0])}
    plots.plot_delay_margin(tmp_path / "margin.png", {"sp": curve}, "t")
    names = ["bands.png", "before_after.png", "histograms.png", "loss.png", "margin.png", "run.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == names
    assert all((tmp_path / name).stat().st_size > 1000 for name in names)
