"""The plant of ``sff run``, started before the launcher has read the scenario (issue 27, item 4).

A cold ``sff run`` used to reach step 0 1.6 s after it began, almost all of it one chain: the
launcher's imports (pydantic's scenario models, 0.33 s), then the plant's interpreter and imports
(0.46 s), then numba's import and the compiled step's load from its cache (0.58 s). The plant is the
chain's long end, and nothing of it needs the scenario until the launcher has read it.

So ``sff run`` starts the plant's process first (``EarlyPlant``, with the standard library's imports
only): it imports what a plant imports while the launcher imports what a launcher imports, on
the other core, and takes numba's part in a thread of its own. When the launcher has checked the
scenario and prepared the run directory it hands the process its command (``become``): one JSON
line on its stdin, ``{"argv", "env", "log", "inputs"}`` - the ``sff plant`` arguments, the child
environment (the run key among it), the plant's log (its stderr from then on) and what ``sff
plant`` makes of its scenario file before it starts (``cli.PlantInputs``: the plant's settings,
the resolved text, the checks' warnings), which the launcher makes from the scenario it validated
and wrote to that file (``cli.plant_inputs_of``; a test holds them equal to the plant's own
reading of the file, ``cli.plant_inputs``), pickled. So the plant never imports the scenario's
models (pydantic: 0.2 s of its CPU, on the path to step 0), and its numba thread loads the
compiled step as soon as the command came. From there it is the ``sff plant`` a cold start would
have run, in the same environment, so the run and its digest are the same. (``inputs`` is null
where the launcher could not make them: the plant then reads the scenario itself and says what
is wrong.)

A launcher that does not need it (a bad scenario, a fault in the launcher) ends it (``discard``:
SIGKILL, as it has done nothing but import; a closed stdin also ends it). One that died before its command came takes
its plant with it (the parent-death signal). If it is gone when its command is due, the plant
starts cold (``start_child``).
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import pickle
import signal
import subprocess
import sys
import threading

from sff.bus.process import PARENT_ENV
from sff.scenarios.launch.children import child_environment, python_command


class EarlyPlant:
    """The launcher's handle on a plant process that is importing before it knows its run."""

    def __init__(self) -> None:
        env = {**child_environment(), PARENT_ENV: str(os.getpid())}
        # ("plant": for ps, which shows this command line all along, the run's own arguments not among it)
        self.process: subprocess.Popen | None = subprocess.Popen(
            python_command("sff.scenarios.launch.early", "plant"), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, env=env, start_new_session=True)

    def become(self, args: list[str], env: dict[str, str], log_path, inputs=None) -> subprocess.Popen | None:
        """Hand the process its ``sff plant`` command, with ``inputs`` (``cli.PlantInputs``: what
        it would make of its scenario); the process (its stdout the launcher's pipe), or None when
        it is gone (the caller starts the plant cold)."""
        request = {"argv": list(args), "env": env, "log": str(log_path), "inputs": pickled(inputs)}
        process, self.process = self.process, None
        if process is None or process.poll() is not None:
            _end(process)
            return None
        try:
            process.stdin.write(json.dumps(request).encode() + b"\n")
            process.stdin.close()
        except OSError:  # it died meanwhile
            _end(process)
            return None
        return process

    def discard(self) -> None:
        """Not needed after all: it ends (it has done nothing yet but import)."""
        process, self.process = self.process, None
        _end(process)


def pickled(inputs) -> str | None:
    """``inputs`` as a command carries them (this one's, or a zygote's request); None (the plant
    reads the scenario itself and says what is wrong, as a cold plant does) where there are none
    or they cannot be pickled."""
    if inputs is None:
        return None
    try:
        return base64.b64encode(pickle.dumps(inputs)).decode()
    except Exception:  # whatever it is, the plant's own reading of the scenario will say
        return None


def unpickled(text: str | None):
    """The inputs ``pickled`` made, or None where there are none or they are unusable (the plant
    then reads the scenario itself, as a cold one)."""
    if not text:
        return None
    try:
        return pickle.loads(base64.b64decode(text))
    except Exception:
        return None


def _end(process: subprocess.Popen | None) -> None:
    if process is None:
        return
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    with contextlib.suppress(OSError):
        process.stdin.close()
    process.wait()
    process.stdout.close()


# --------------------------------------------------------------------------
# the process
# --------------------------------------------------------------------------

def _load_numeric_core(command_came: threading.Event, request: dict) -> None:
    """The thread that imports numba, h5py and the numeric core, then - once the command has
    brought the plant's settings - loads its compiled step from numba's cache (never compiles:
    ``sff run`` compiled it before it started anything)."""
    import sff.plant.core  # noqa: F401 - numba's import
    from sff.plant.links import LinkSeries  # noqa: F401 - h5py's import
    from sff.scenarios.launch.zygote import load_compiled_step

    command_came.wait()
    inputs = request.get("inputs")
    if inputs is not None and "--bare" not in request["argv"]:
        load_compiled_step(inputs.settings)


def main() -> int:
    from sff.bus.process import die_with_parent

    die_with_parent()  # the launcher died before it had a use for us
    import sff.plant.process  # noqa: F401 - zenoh, numpy, msgpack
    import sff.scenarios.cli  # noqa: F401 - (not the scenario's models: the launcher has read the scenario)

    command_came, request = threading.Event(), {}
    threading.Thread(target=_load_numeric_core, args=(command_came, request), daemon=True,
                     name="numeric core").start()
    line = sys.stdin.buffer.readline()
    if not line:  # discarded
        command_came.set()
        os._exit(0)
    try:
        request.update(json.loads(line))
        argv, env, log = list(request["argv"]), dict(request["env"]), request["log"]
    except (ValueError, KeyError, TypeError):
        command_came.set()
        return 2
    request["inputs"] = unpickled(request.get("inputs"))
    command_came.set()
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 2)
    os.close(fd)
    fd = os.open(os.devnull, os.O_RDONLY)  # as a cold plant's
    os.dup2(fd, 0)
    os.close(fd)
    os.environ.update(env)  # (never cleared first: the thread may be reading numba's settings)
    for key in set(os.environ) - set(env):
        del os.environ[key]
    sys.argv = ["sff", *argv]
    from sff.scenarios.cli import finish
    from sff.scenarios.cli import main as sff_main

    finish(sff_main(argv, request.get("inputs")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
