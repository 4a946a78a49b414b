"""Checkpoints of a tuning run: JSON files written atomically, the newest two kept.

A checkpoint holds the optimiser's state as the flat list of its leaves; it is restored into the
structure that `optimizer.init` builds, so a foreign or truncated file is refused, never half-read.
Floats are written with `repr` precision, so a resumed run continues bit for bit.
"""

import json
import re
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from legjax.io import write_json

FORMAT = "legjax-tune-checkpoint/1"
_NAME = re.compile(r"^checkpoint-(\d{6})\.json$")
KEEP = 2


def _leaves_to_json(tree) -> list:
    return [{"dtype": str(np.asarray(x).dtype), "value": np.asarray(x).tolist()} for x in jax.tree_util.tree_leaves(tree)]


def _leaves_from_json(template, leaves: list):
    flat, treedef = jax.tree_util.tree_flatten(template)
    if len(leaves) != len(flat):
        raise ValueError(f"optimizer state has {len(leaves)} leaves, expected {len(flat)}")
    restored = []
    for ref, item in zip(flat, leaves):
        value = np.asarray(item["value"], dtype=np.dtype(item["dtype"]))
        if value.shape != np.shape(ref) or value.dtype != np.asarray(ref).dtype:
            raise ValueError(f"optimizer state leaf of shape {value.shape}/{value.dtype}, expected {np.shape(ref)}/{np.asarray(ref).dtype}")
        restored.append(jnp.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, restored)


def save(directory: Path, step: int, run_id: str, state: dict, opt_state) -> Path:
    """Write checkpoint-<step>.json and drop all but the newest KEEP checkpoints."""
    path = directory / f"checkpoint-{step:06d}.json"
    payload = {"format": FORMAT, "run_id": run_id, "step": step, **state, "opt_state": _leaves_to_json(opt_state)}
    write_json(path, payload)
    for old in sorted(checkpoints(directory))[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def checkpoints(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if _NAME.match(p.name))


def load_latest(directory: Path, run_id: str, opt_template: Callable[[int], object]) -> tuple[dict | None, object, list[str]]:
    """The newest checkpoint that loads; corrupt ones are skipped (and reported), never deleted.

    Returns (state, opt_state, warnings); state is None when no checkpoint loads.
    """
    warnings = []
    for path in reversed(checkpoints(directory)):
        try:
            data = json.loads(path.read_text())
            if not isinstance(data, dict):
                raise ValueError(f"it holds a JSON {type(data).__name__}, not an object")
            if data.get("format") != FORMAT or data.get("run_id") != run_id:
                raise ValueError("it belongs to another run or format")
            # The saved state belongs to the stage of the last step run (step − 1).
            opt_state = _leaves_from_json(opt_template(max(int(data["step"]) - 1, 0)), data.pop("opt_state"))
            return data, opt_state, warnings
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError) as err:
            warnings.append(f"skipping unreadable checkpoint {path.name}: {err}")
    return None, None, warnings
