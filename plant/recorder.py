"""results.h5: one row per step, written as the run goes, and nothing lost on a kill.

Rows are written to HDF5 in blocks of ``flush_steps`` and the file is flushed after each block,
so a file cut at any moment still opens and holds every block written before. The rows of the
block in progress also go, one write per step, to a journal beside it (``results.h5.journal``,
fixed-size float64 records that start with the step index). A run that stops normally (also on
Ctrl-C, SIGTERM or a failure) writes its partial block and removes the journal; after a kill,
``recover`` appends the journal's complete records to the file, so results.h5 then holds every
step the plant completed.
"""

from __future__ import annotations

from pathlib import Path

import os

import h5py
import numpy as np

# name: (shape of one row after the step axis, per follower?, dtype, unit)
DATASETS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "t": ((), "f8", "s"),
    "q": ((3,), "f8", "m"),
    "v": ((3,), "f8", "m/s"),
    "q_des": ((3,), "f8", "m"),
    "v_des": ((3,), "f8", "m/s"),
    "u": ((3,), "f8", "N"),
    "u_cmd": ((3,), "f8", "N"),
    "s": ((3,), "f8", "m"),
    "weights_norm": ((), "f8", "1"),
    "nn_active": ((), "i1", "1"),
}
PER_FOLLOWER = {name for name in DATASETS if name != "t"}


class Recorder:
    def __init__(self, path: Path, n_followers: int, attrs: dict, flush_steps: int = 50) -> None:
        self.path = Path(path)
        self.n_followers = n_followers
        self.flush_steps = int(flush_steps)
        self.file = h5py.File(self.path, "w", track_order=True)
        for key, value in attrs.items():
            self.file.attrs[key] = value
        self.buffers: dict[str, np.ndarray] = {}
        self.datasets: dict[str, h5py.Dataset] = {}
        for name, (row_shape, dtype, unit) in DATASETS.items():
            shape = ((n_followers,) if name in PER_FOLLOWER else ()) + row_shape
            self.buffers[name] = np.zeros((self.flush_steps, *shape), dtype=dtype)
            ds = self.file.create_dataset(
                name,
                shape=(0, *shape),
                maxshape=(None, *shape),
                chunks=(self.flush_steps, *shape),
                dtype=dtype,
                track_times=False,
            )
            ds.attrs["units"] = unit
            self.datasets[name] = ds
        self.file.attrs["steps_written"] = 0
        self.file.flush()
        self.pending = 0
        self.steps_written = 0
        self.journal_path = journal_path(self.path)
        self.journal = os.open(self.journal_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)

    def append(self, **row: np.ndarray | float) -> None:
        """One step's values, one keyword per dataset."""
        i = self.pending
        for name, buffer in self.buffers.items():
            buffer[i] = row[name]
        record = [np.array([self.steps_written + i], dtype="f8")]
        record += [buffer[i].ravel().astype("f8", copy=False) for buffer in self.buffers.values()]
        os.write(self.journal, np.concatenate(record).tobytes())
        self.pending += 1
        if self.pending == self.flush_steps:
            self.flush()

    def flush(self) -> None:
        if self.pending == 0:
            return
        start = self.steps_written
        stop = start + self.pending
        for name, buffer in self.buffers.items():
            ds = self.datasets[name]
            ds.resize(stop, axis=0)
            ds[start:stop] = buffer[: self.pending]
        self.steps_written = stop
        self.pending = 0
        self.file.attrs["steps_written"] = stop
        self.file.flush()
        os.ftruncate(self.journal, 0)
        os.lseek(self.journal, 0, os.SEEK_SET)

    def close(self) -> None:
        if self.file.id.valid:
            self.flush()
            self.file.close()
            os.close(self.journal)
            os.unlink(self.journal_path)


def journal_path(results_path: Path) -> Path:
    return Path(f"{results_path}.journal")


def recover(results_path: Path) -> int:
    """Append the journal's complete rows to a results.h5 left by a killed plant.

    Returns the number of rows recovered (0 when there is no journal). Records of steps the file
    already holds (a kill between a block's flush and the journal's truncation) are skipped.
    """
    path = journal_path(results_path)
    if not path.exists():
        return 0
    raw = path.read_bytes()
    with h5py.File(results_path, "a") as f:
        shapes = [f[name].shape[1:] for name in DATASETS]
        widths = [int(np.prod(shape)) for shape in shapes]
        record_floats = 1 + sum(widths)
        records = np.frombuffer(raw[: len(raw) - len(raw) % (8 * record_floats)], dtype="f8")
        records = records.reshape(-1, record_floats)
        have = int(f.attrs.get("steps_written", f["t"].shape[0]))
        records = records[records[:, 0] >= have]
        in_order = records[:, 0] == np.arange(have, have + len(records))
        records = records[: len(records) if in_order.all() else int(np.argmin(in_order))]
        if len(records):
            column = 1
            for name, shape, width in zip(DATASETS, shapes, widths):
                ds = f[name]
                ds.resize(have + len(records), axis=0)
                ds[have:] = records[:, column : column + width].reshape(-1, *shape).astype(ds.dtype)
                column += width
            f.attrs["steps_written"] = have + len(records)
    path.unlink()
    return len(records)
