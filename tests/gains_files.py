"""A tuner's gains file written by hand, for the tests of what its "structure" carries."""

import json

import legjax


def smc_gains_file(tmp_path, gains: dict, structure: dict):
    """The path of an smc gains file holding `gains` and the tuner's `structure` record."""
    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"scheme": "smc", "gains": gains, "structure": structure}))
    return path


def replayed_config(tmp_path, gains: dict, structure: dict, **told) -> legjax.Config:
    """The Config `legjax.configure` builds for such a file under the lowpass force sensor, with
    the options `told` given beside it (which win over the file's)."""
    return legjax.configure("smc", force_sensor="lowpass", gains=str(smc_gains_file(tmp_path, gains, structure)), **told)[0]
