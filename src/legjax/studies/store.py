"""A study's chunk files: every finished chunk on disk, keyed by its global sample indices, so
that a study killed mid-way resumes with nothing finished lost or computed twice.

<out>/chunks/chunk-d<delay index>-<first sample>-<end>.npz holds one chunk's metrics (its rows in
sample order), the chunk's sample indices and the study's fingerprint. Each file is written to
a temporary name and renamed (`legjax.io.save_npz`), so a file under its final name is always
whole; a chunk whose file is missing, unreadable or of another study is simply computed again.
"""

import contextlib
import shutil
import zipfile
from pathlib import Path

import numpy as np

from legjax.io import save_npz, temporaries
from legjax.studies.montecarlo import Chunk

CHUNKS = "chunks"


class ChunkStore:
    def __init__(self, out: str | Path, fingerprint: str):
        self.directory = Path(out) / CHUNKS
        self.fingerprint = fingerprint

    def path(self, chunk: Chunk) -> Path:
        return self.directory / f"chunk-{chunk.name}.npz"

    def write(self, chunk: Chunk, metrics: dict[str, np.ndarray]) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        arrays = {**metrics, "_index": np.arange(chunk.start, chunk.stop), "_fingerprint": np.asarray(self.fingerprint)}
        save_npz(self.path(chunk), arrays)

    def read(self, chunk: Chunk) -> dict[str, np.ndarray] | None:
        """The chunk's metrics, or None if its file is missing, unreadable or not this study's."""
        path = self.path(chunk)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            return None
        index = arrays.pop("_index", None)
        stamp = arrays.pop("_fingerprint", None)
        if stamp is None or str(stamp) != self.fingerprint or index is None or not np.array_equal(index, np.arange(chunk.start, chunk.stop)):
            return None
        if any(value.shape[:1] != (chunk.stop - chunk.start,) for value in arrays.values()):
            return None
        return arrays

    def finished(self, chunks: list[Chunk]) -> np.ndarray:
        """Whether each chunk has a whole file of this study (bool array, chunk order)."""
        return np.asarray([self.read(c) is not None for c in chunks], dtype=bool)

    def remove_temporaries(self, writer: str | None = None) -> list[Path]:
        """Delete the temporary files a killed writer left (all, or only `writer`'s; io.writer_tag)."""
        stale = temporaries(self.directory, writer)
        for path in stale:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        return stale

    def remove(self) -> None:
        """Delete every chunk file (once the study's samples.npz holds them all)."""
        shutil.rmtree(self.directory, ignore_errors=True)
