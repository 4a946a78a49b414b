"""The suite's kept compilation cache (tests/conftest.py) is tidied before a run: entries cut short
by an interrupted write are removed, whole ones are kept, and past its bound the oldest go first."""

import os

import conftest
from jax._src.compilation_cache import compress_executable, decompress_executable


def _entry(directory, name, payload: bytes, mtime: float):
    path = directory / f"jit_{name}-{'0' * 64}-cache"
    path.write_bytes(compress_executable(payload))
    os.utime(path, (mtime, mtime))
    return path


def test_a_cut_short_entry_is_removed_and_whole_ones_kept(tmp_path):
    whole = _entry(tmp_path, "whole", b"x" * 4000, 1000.0)
    cut = _entry(tmp_path, "cut", os.urandom(4000), 1000.0)
    cut.write_bytes(cut.read_bytes()[:-100])  # a write stopped before its end
    other = tmp_path / "notes-cache"  # not named as JAX names an entry: not the tidying's to remove
    other.write_bytes(b"not an entry")
    assert conftest.tidy_cache(str(tmp_path)) == (1, 0)
    assert whole.exists() and not cut.exists() and other.exists()
    assert decompress_executable(whole.read_bytes()) == b"x" * 4000


def test_only_entries_written_since_the_last_check_are_read(tmp_path):
    conftest.tidy_cache(str(tmp_path))  # the first check: marks the time
    checked = (tmp_path / conftest._CHECKED).stat().st_mtime
    old = _entry(tmp_path, "old", b"y" * 100, checked - 100)
    old.write_bytes(b"not an entry")  # cut short before the last check (and so not read again)
    os.utime(old, (checked - 100, checked - 100))
    new = _entry(tmp_path, "new", b"z" * 100, checked + 100)
    new.write_bytes(new.read_bytes()[:5])
    os.utime(new, (checked + 100, checked + 100))
    assert conftest.tidy_cache(str(tmp_path)) == (1, 0)
    assert old.exists() and not new.exists()


def test_past_its_bound_the_oldest_entries_go_first(tmp_path, monkeypatch):
    monkeypatch.setattr(conftest, "PRUNE_ABOVE", 2500)
    monkeypatch.setattr(conftest, "PRUNE_TO", 1500)
    paths = [_entry(tmp_path, f"e{i}", os.urandom(1000), 1000.0 + i) for i in range(4)]  # ~1 kB each, oldest first
    assert conftest.tidy_cache(str(tmp_path)) == (0, 3)
    assert [p.exists() for p in paths] == [False, False, False, True]
