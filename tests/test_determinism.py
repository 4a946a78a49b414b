"""The same command with the same seed writes bit-identical files (timing fields aside), and the
random streams are derived from the seed by fold_in, never reused."""

import json

import jax
import numpy as np

import legjax
from legjax.mc import main as mc_main
from legjax.simulate import main as simulate_main
from legjax.studies import Study
from legjax.studies.montecarlo import sample_inputs

TIMING = ("elapsed_s",)


def test_simulate_writes_the_same_bytes_twice(tmp_path, capsys):
    outputs = []
    for run in ("a", "b"):
        path = tmp_path / f"{run}.npz"
        assert simulate_main(["--scheme", "smc", "--T", "3", "--seed", "5", "--out", str(path)]) == 0
        outputs.append((path.read_bytes(), capsys.readouterr().out))
    assert outputs[0] == outputs[1]


def test_mc_writes_the_same_files_twice(tmp_path, capsys):
    runs = []
    for run in ("a", "b"):
        out = tmp_path / run
        argv = ["--scheme", "ladrc", "--n", "4", "--T", "1", "--mismatch", "0.2", "--seed", "9", "--quiet", "--out", str(out)]
        assert mc_main(argv) == 0
        summary = json.loads((out / "summary.json").read_text())
        for key in TIMING:
            summary.pop(key)
        summary.pop("command")  # names the --out directory
        runs.append({"summary": summary, "csv": (out / "summary.csv").read_bytes(), "npz": (out / "samples.npz").read_bytes()})
    capsys.readouterr()
    assert runs[0] == runs[1]


def test_every_sample_has_its_own_key_and_plant_draw():
    config, params = legjax.configure("sp", T=3.0)
    study = Study(config, params, n=2000, seed=3, mismatch=0.2)
    keys, p_true = sample_inputs(study, jax.numpy.arange(2000))
    keys, p_true = np.asarray(keys), np.asarray(p_true)
    assert len({tuple(k) for k in keys}) == 2000  # no disturbance stream is reused
    assert len({tuple(p) for p in p_true}) == 2000  # nor a plant perturbation
    # The plant factors come from fold_in(key, 1), a stream of their own: not sample 1's key.
    assert not np.array_equal(np.asarray(jax.random.fold_in(keys[0], 1)), keys[1])
    # A second study with another seed shares no key with the first.
    other, _ = sample_inputs(Study(config, params, n=2000, seed=4), jax.numpy.arange(2000))
    assert not {tuple(k) for k in keys} & {tuple(k) for k in np.asarray(other)}
