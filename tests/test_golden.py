"""Reproducibility: the seeded metrics of every scheme under every disturbance, against a golden file.

The file was written by `python tests/test_golden.py --update` (float64, CPU). A change that moves any
metric by more than RTOL (relative, with ATOL as the absolute floor) fails here and must either be a
bug or come with a regenerated file and a commit message that says why the numbers moved.
"""

import json
import sys
from pathlib import Path

import pytest

import legjax

GOLDEN = Path(__file__).resolve().parent / "data" / "golden_metrics.json"
T, SEED = 3.0, 7  # the horizon and seed of test_against_reference: the compiled rollouts are shared
RTOL, ATOL = 1e-7, 1e-10
# Where a force error is round-off (MPC without a disturbance: e_f ≈ 1e-13 N) its argmax is noise:
# the time and error rate of a peak below this are not compared.
PEAK_FLOOR = 1e-6
CASES = [(scheme, dist) for scheme in legjax.SCHEMES for dist in legjax.DISTURBANCES]


def _metrics(scheme: str, disturbance: str) -> dict:
    return legjax.run(scheme, disturbance=disturbance, T=T, seed=SEED).metrics


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(GOLDEN.read_text())


def test_the_golden_file_covers_every_scheme_and_disturbance(golden):
    assert sorted(golden["cases"]) == sorted(f"{s}/{d}" for s, d in CASES)
    assert golden["T"] == T and golden["seed"] == SEED


@pytest.mark.parametrize("scheme,disturbance", CASES)
def test_seeded_metrics_match_the_golden_file(golden, scheme, disturbance):
    assert_matches(golden["cases"][f"{scheme}/{disturbance}"], _metrics(scheme, disturbance))


def assert_matches(expected: dict, actual: dict) -> None:
    """One case's metrics against the golden file's, to RTOL (tests/test_default_flags.py too)."""
    assert sorted(actual) == sorted(expected)
    for name, value in expected.items():
        peak = name.replace("f_ref_at_peak", "peak").replace("t_peak", "peak").replace("error_rate", "peak")
        if peak != name and expected[peak] < PEAK_FLOOR:
            continue
        if value is None or isinstance(value, bool):
            assert actual[name] == value, name
        else:
            assert actual[name] == pytest.approx(value, rel=RTOL, abs=ATOL), name


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit("usage: python tests/test_golden.py --update")
    import jax

    jax.config.update("jax_enable_x64", True)
    cases = {f"{s}/{d}": _metrics(s, d) for s, d in CASES}
    tmp = GOLDEN.with_suffix(".tmp")
    tmp.write_text(json.dumps({"T": T, "seed": SEED, "cases": cases}, indent=1, sort_keys=True) + "\n")
    tmp.replace(GOLDEN)
    print(f"wrote {GOLDEN}: {len(cases)} cases")
