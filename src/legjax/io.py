"""Files: atomic writes, trajectory archives and gains files. Nothing a user wrote is half-overwritten."""

import contextlib
import csv
import io
import json
import os
import re
import secrets
import socket
import subprocess
import zipfile
from pathlib import Path

import numpy as np

from legjax.checks import InputError
from legjax.rollout import Trajectory

NPZ_FIELDS = ("t", "theta", "dtheta", "theta_ref", "f", "f_ref", "tau", "tau_applied", "d", "regular", "theta1_star", "measurement")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path`; on success rename it over `path`, else delete it.

    The temporary file is created as open(path, "w") would create `path` (mode 0o666 less the
    umask, or what the directory's default ACL gives), so the output gets that mode; the process
    umask is neither read nor changed."""
    path = Path(path)
    tmp = _create_beside(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _create_beside(path: Path) -> Path:
    """A new empty file .<stem>.<writer>-<8 random hex digits><suffix> in path's directory (writer:
    `writer_tag()`), made with O_CREAT | O_EXCL (never an existing file) and mode 0o666, which the
    kernel masks as for open()."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    tag = writer_tag()
    for _ in range(100):
        tmp = path.parent / f".{path.stem}.{tag}-{secrets.token_hex(4)}{path.suffix or '.tmp'}"
        try:
            fd = os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name beside {str(path)!r}")  # pragma: no cover - 100 collisions of 32 random bits


def writer_tag(pid: int | None = None) -> str:
    """'<host>-<pid>': who writes a temporary file (this process, or process `pid` on this host), so
    that the temporaries a dead process left on a shared directory can be told from a live one's."""
    host = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname().split(".")[0]) or "host"
    return f"{host}-{os.getpid() if pid is None else pid}"


_TEMPORARY = re.compile(r"^\.(?P<stem>.+)\.(?P<writer>[A-Za-z0-9_]+-\d+)-[0-9a-f]{8}(?P<suffix>\.[^.]+)$")


def temporaries(directory: str | os.PathLike, writer: str | None = None) -> list[Path]:
    """The temporary files `atomic_path` left in `directory` (all, or only `writer`'s), which a
    process killed while writing never renamed: never whole outputs, always safe to delete once
    their writer is gone."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = []
    for entry in directory.iterdir():
        match = _TEMPORARY.match(entry.name)
        if match and entry.is_file() and (writer is None or match["writer"] == writer):
            found.append(entry)
    return sorted(found)


def check_output_path(path: str | os.PathLike, suffixes: tuple[str, ...], what: str) -> Path:
    """Refuse an output path that cannot be written, before any work is done."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise InputError(f"{what} path {str(path)!r} must end in one of {list(suffixes)}")
    if path.is_dir():
        raise InputError(f"{what} path {str(path)!r} is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{what} path {str(path)!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{what} path {str(path)!r}: directory {str(parent)!r} is not writable")
    return path


def save_trajectory(path: str | os.PathLike, traj: Trajectory, metrics: dict | None = None) -> None:
    """Write the trajectory's arrays (and the metrics as JSON text under 'metrics') to a .npz."""
    arrays = {name: np.asarray(getattr(traj, name)) for name in NPZ_FIELDS}
    arrays["diverged"] = np.asarray(traj.diverged)
    arrays["t_diverged"] = np.asarray(traj.t_diverged)
    for name, array in arrays.items():
        if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
            raise RuntimeError(f"refusing to write non-finite values in {name!r}")  # a legjax bug
    if metrics is not None:
        arrays["metrics"] = np.asarray(json.dumps(metrics))
    save_npz(path, arrays)


def save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """np.savez's format (np.load reads it), written atomically and reproducibly: the archive's
    entries carry a fixed date, so the same arrays give the same bytes."""
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as archive:
            for name, array in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                with archive.open(info, "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(array), allow_pickle=False)


def json_safe(obj):
    """obj with every non-finite float as None (JSON has no inf or NaN, and gains files refuse
    them): a diverged baseline's loss is +inf."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` to `path` through a temporary file renamed over it (`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2) + "\n")


def write_csv(path: str | os.PathLike, rows: list[dict]) -> None:
    """Rows (dicts with the keys of the first) as CSV with a header, written atomically; floats
    as Python's shortest round-trip text, None as an empty cell; no rows: an empty file."""
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    with atomic_path(path) as tmp:
        tmp.write_text(buffer.getvalue())


def git_commit(directory: str | os.PathLike | None = None) -> str | None:
    """The commit checked out where `directory` lies (default: legjax's own source), with
    "-dirty" appended when a tracked file under `directory` differs from it (files outside it,
    such as outputs, do not count); None outside a git checkout or without git. For provenance
    records (a tuning run's gains.json)."""
    here = Path(directory) if directory is not None else Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."], cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if sha.returncode != 0 or not sha.stdout.strip():
        return None
    return sha.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def load_gains_file(path: str | os.PathLike, scheme: str) -> dict:
    """The gains mapping of a JSON gains file.

    Accepted layouts: a flat {name: value} mapping, or an object with a "gains" mapping (as the
    tuner writes) and optionally "scheme", which must then match.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"gains file {str(path)!r} does not exist or is not a file")
    try:
        data = json.loads(path.read_text(), parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as err:
        raise InputError(f"gains file {str(path)!r} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise InputError(f"gains file {str(path)!r} must hold a JSON object, got {type(data).__name__}")
    if "gains" in data:
        file_scheme = data.get("scheme", scheme)
        if file_scheme != scheme:
            raise InputError(f"gains file {str(path)!r} is for scheme {file_scheme!r}, not {scheme!r}")
        data = data["gains"]
        if not isinstance(data, dict):
            raise InputError(f"gains file {str(path)!r}: 'gains' must be an object")
    return data


STRUCTURE_FIELDS = ("z0_mode", "force_law", "force_reference", "force_samples", "command_scaling", "force_decoupling", "smith_filter")


def load_gains_structure(path: str | os.PathLike) -> dict:
    """The Config fields a tuner's gains file says its gains were tuned with ("structure": the LESO's
    ẑ(0) mode, the force law, its reference and its samples, the Smith filter), or {} for a file without them."""
    data = json.loads(Path(path).read_text(), parse_constant=_reject_constant)  # load_gains_file checked it
    structure = data.get("structure") if isinstance(data, dict) else None
    if not isinstance(structure, dict):
        return {}
    return {name: structure[name] for name in STRUCTURE_FIELDS if name in structure}


def recorded_run_options(path: str | os.PathLike) -> dict:
    """The predictor, force sensor and its bandwidth a tuner's gains file says its run used (its
    "options" record), or {} (a plain gains file, or one that cannot be read: the gains loader
    reports that with its own message). `simulate`, `mc` and `margins` replay the gains with them
    unless told otherwise, so that a tuned sp is not replayed with the oracle predictor or a smc
    tuned under the lowpass sensor with ideal sensing."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    options = data.get("options") if isinstance(data, dict) else None
    if not isinstance(options, dict):
        return {}
    out = {name: options[name] for name in ("predictor", "force_sensor") if isinstance(options.get(name), str)}
    if isinstance(options.get("force_bandwidth"), (int, float)) and out.get("force_sensor") == "lowpass":
        out["force_bandwidth"] = float(options["force_bandwidth"])
    return out


def _reject_constant(name: str):
    raise InputError(f"{name} is not allowed in a gains file")
