"""Every command line against malformed gains files and arguments: exit status 2, one line on
stderr (after at most the float64 notice), no traceback, nothing written, no existing file changed."""

import json

import pytest

from experiments.reproduce import main as reproduce_main
from legjax.bench.__main__ import main as bench_main
from legjax.margins import main as margins_main
from legjax.mc import main as mc_main
from legjax.simulate import main as simulate_main
from legjax.tune import main as tune_main

SMC = {"Kp": [5.0, 2.0], "Kf": 140.0, "Delta": 0.3}
GAINS_FILES = {
    "empty": "",
    "truncated": json.dumps(SMC)[:-7],
    "a list": json.dumps([5.0, 2.0, 140.0, 0.3]),
    "a string gain": json.dumps(dict(SMC, Kf="140")),
    "a null gain": json.dumps(dict(SMC, Delta=None)),
    "a huge gain": json.dumps(SMC).replace("140.0", "1e400"),  # json reads Infinity
    "NaN": json.dumps(dict(SMC, Kf=float("nan"))),
    "a negative gain": json.dumps(dict(SMC, Delta=-0.3)),
    "a missing gain": json.dumps({"Kp": [5.0, 2.0], "Kf": 140.0}),
    "an unknown gain": json.dumps(dict(SMC, Kd=1.0)),
    "a wrong shape": json.dumps(dict(SMC, Kp=[5.0, 2.0, 1.0])),
    "another scheme's file": json.dumps({"scheme": "mpc", "gains": {"k1": 15.42, "k2": 5.55}}),
    "binary": "\x00\xff\xfe garbage",
}
COMMANDS = {
    "simulate": (simulate_main, lambda d: ["--scheme", "smc", "--T", "1", "--out", str(d / "run.npz")]),
    "mc": (mc_main, lambda d: ["--scheme", "smc", "--n", "2", "--T", "1", "--out", str(d / "mc")]),
    "margins": (margins_main, lambda d: ["--scheme", "smc", "--json", str(d / "m.json")]),
}


def _one_line_error(capsys, prog: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err  # exactly one line: no float64 notice before it
    assert "Traceback" not in captured.err and captured.out == ""
    assert lines[-1].startswith(f"python -m {prog}: error: "), lines[-1]
    return lines[-1]


def _snapshot(directory):
    return {p.name: p.read_bytes() for p in directory.iterdir() if p.is_file()}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case", GAINS_FILES)
def test_malformed_gains_file(tmp_path, capsys, command, case):
    main, argv = COMMANDS[command]
    gains = tmp_path / "gains.json"
    gains.write_text(GAINS_FILES[case])
    (tmp_path / "mine.txt").write_text("user data")
    before = _snapshot(tmp_path)
    assert main([*argv(tmp_path), "--gains", str(gains)]) == 2
    _one_line_error(capsys, f"legjax.{command}")
    assert _snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["gains.json", "mine.txt"]


@pytest.mark.parametrize("command", COMMANDS)
def test_a_directory_where_the_gains_file_should_be(tmp_path, capsys, command):
    main, argv = COMMANDS[command]
    (tmp_path / "gains.json").mkdir()
    assert main([*argv(tmp_path), "--gains", str(tmp_path / "gains.json")]) == 2
    assert "is not a file" in _one_line_error(capsys, f"legjax.{command}")


BAD_ARGUMENTS = {
    "simulate": [["--scheme", "smc", "--T", "abc"], ["--scheme", "smc", "--dt", "-1"], ["--scheme", "smc", "--seed", "-5"],
                 ["--scheme", "smc", "--delay", "nan"], ["--scheme", "sp", "--saturation", "-200"], ["--scheme"]],
    "tune": [["--scheme", "smc", "--steps", "0"], ["--scheme", "smc", "--lr", "-1"], ["--scheme", "smc", "--batch", "1e9"],
             ["--scheme", "smc", "--tune", "nothing"], ["--scheme", "smc", "--bound", "Kf=5:1"]],
    "mc": [["--scheme", "smc", "--n", "0"], ["--scheme", "smc", "--mismatch", "1"], ["--scheme", "sp", "--delay", "3:1:0.5"],
           ["--scheme", "sp", "--delay", ""], ["--scheme", "sp", "--delay", "0:40:10"], ["--scheme", "smc", "--chunk", "-1"]],
}  # fmt: skip


MAINS = {"simulate": simulate_main, "tune": tune_main, "mc": mc_main}


@pytest.mark.parametrize("command,argv", [(c, a) for c, cases in BAD_ARGUMENTS.items() for a in cases], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_malformed_arguments(tmp_path, capsys, monkeypatch, command, argv):
    monkeypatch.chdir(tmp_path)
    main = MAINS[command]
    assert main(argv) == 2
    _one_line_error(capsys, f"legjax.{command}")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("case", [c for c in GAINS_FILES if c not in ("a negative gain", "a wrong shape", "a missing gain", "an unknown gain")])
def test_resume_from_a_malformed_run_json(tmp_path, capsys, case):
    run = tmp_path / "tuned"
    run.mkdir()
    (run / "run.json").write_text(GAINS_FILES[case])
    before = _snapshot(run)
    assert tune_main(["--resume", str(run)]) == 2
    assert "run.json" in _one_line_error(capsys, "legjax.tune")
    assert _snapshot(run) == before and sorted(p.name for p in run.iterdir()) == ["run.json"]


@pytest.mark.parametrize("argv", [["--json"], ["--json", "out.csv"], ["--quick", "--slow"]])
def test_bench_arguments(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    assert bench_main(argv) == 2
    _one_line_error(capsys, "legjax.bench")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [["--n", "-1"], ["--chunk", "0"], ["--report", "x.html"], ["--skip-mc", "--out", "nowhere-yet"]])
def test_reproduce_arguments(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    assert reproduce_main(argv) == 2
    _one_line_error(capsys, "experiments.reproduce")
    assert list(tmp_path.iterdir()) == []


CHECKPOINTS = {
    "empty": "", "truncated": '{"format": "legjax-tune-checkpoint/1", "step": ', "a list": "[1, 2, 3]",
    "another run": None, "wrong types": None, "NaN state": None, "binary": "\x00\xff",
}  # fmt: skip


def test_malformed_checkpoints_are_skipped_with_a_warning(tmp_path):
    """load_latest falls back past every unreadable checkpoint to the newest good one, or to none."""
    import jax
    import optax

    from legjax.tuning import checkpoint as ckpt

    jax.config.update("jax_enable_x64", True)
    def template(step):  # the optimiser state a step resumes with
        return optax.adam(0.1).init(jax.numpy.zeros(3))

    opt = template(0)
    good = ckpt.save(tmp_path, 1, "run-a", {"phi": [0.0, 0.0, 0.0], "step": 1}, opt)
    ckpt.save(tmp_path, 2, "run-b", {"phi": [1.0, 1.0, 1.0], "step": 2}, opt)  # "another run"
    payload = json.loads(good.read_text())
    bad = {"wrong types": dict(payload, step="three", opt_state="x"), "NaN state": dict(payload, opt_state=[[float("nan")]])}
    step = 3
    for name, text in CHECKPOINTS.items():
        if text is None and name in bad:
            text = json.dumps(bad[name])
        elif text is None:
            continue
        (tmp_path / f"checkpoint-{step:06d}.json").write_text(text)
        step += 1
    state, opt_state, warnings = ckpt.load_latest(tmp_path, "run-a", template)
    assert state is not None and state["step"] == 1, warnings  # the one good checkpoint of this run
    assert len(warnings) == step - 2  # every newer file was reported and skipped
    assert all("skipping unreadable checkpoint" in w for w in warnings)
