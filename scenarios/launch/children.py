"""How sff starts its child processes: the interpreter, the import path and the environment they
get. Light to import (the standard library only): ``sff run`` starts its plant with it before it
imports anything else (``scenarios.launch.early``)."""

from __future__ import annotations

import os
import site
import sys
from pathlib import Path

# Thread pools for processes that each do one small thing: one worker per Zenoh runtime, one
# thread for the numeric libraries (set only where the user has not set them).
CLAIMED_ENV = "SFF_CLAIMED_RUN_DIR"  # the launcher tells its plant that the directory is claimed for it
CHILD_ENV = {
    "ZENOH_RUNTIME": "(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
                     "rx: (worker_threads: 1), net: (worker_threads: 1))",
    "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
}


def sff_root() -> Path:
    """The directory the running sff is imported from: a site-packages directory, or a checkout."""
    import sff

    return Path(sff.__file__).resolve().parent.parent


def child_environment() -> dict[str, str]:
    """The environment of a child process: ours, with CHILD_ENV's thread-pool sizes where we set none,
    and the import path of the sff we run: a child imports the same copy (``python_command``)."""
    env = {**os.environ, **{key: value for key, value in CHILD_ENV.items() if not os.environ.get(key)}}
    root = str(sff_root())
    if root not in {str(Path(p).resolve()) for p in site.getsitepackages()}:  # a checkout: put it first
        given = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
        env["PYTHONPATH"] = os.pathsep.join([root, *given])
    return env


def python_command(module: str, *args: str) -> list[str]:
    """``python -m module`` in this interpreter, without the working directory on its import path
    (-P): a checkout there would shadow the sff this process runs, and numba would compile both."""
    return [sys.executable, "-P", "-m", module, *args]


def child_command(*args: str) -> list[str]:
    return python_command("sff.scenarios.cli", *args)
