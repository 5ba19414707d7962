"""What every sff process does the same way: logging, signals, dying with its launcher."""

from __future__ import annotations

import ctypes
import enum
import logging
import os
import signal
import sys
from collections.abc import Callable

PR_SET_PDEATHSIG = 1
PARENT_ENV = "SFF_PARENT_PID"
READY_LINE = "SFF-PLANT-LISTENING"  # the plant's first line on stdout, with its endpoint
AGENT_READY_LINE = "SFF-AGENT-DECLARED"  # an agent process has imported, parsed and declared: its start-up work is done


class RunStatus(enum.StrEnum):
    """What a run was, as summary.json, the Stop message and the sweep's rows say it (a str: JSON
    writes it as the word)."""

    COMPLETED = "completed"  # the clean lockstep result
    DEGRADED = "degraded"  # completed, but a follower's thrust was substituted with no scheduled fault to explain it
    FAILED = "failed"
    INTERRUPTED = "interrupted"


# The exit codes of every sff process and command (README.md and docs/running.md, "Exit codes"):
EXIT_OK = 0  # the run completed (or the command did its work)
EXIT_FAILED = 1  # the run failed or was degraded: it is not the clean result
EXIT_BAD_INPUT = 2  # a scenario, an argument or a file is wrong: nothing ran
EXIT_LAW_FAILED = 3  # an agent's control law raised: the launcher stops the run at once (it is not the law's result)
EXIT_INTERRUPTED = 128 + signal.SIGINT  # 130: Ctrl-C (or SIGTERM: a process winds down as on Ctrl-C)
EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE  # 141: the command did its work, but whoever read its output left first


def exit_code_of(status: RunStatus) -> int:
    """The exit code of a process whose run ended so."""
    return {RunStatus.COMPLETED: EXIT_OK, RunStatus.INTERRUPTED: EXIT_INTERRUPTED}.get(status, EXIT_FAILED)


def exit_code_of_signal(signum: int) -> int:
    """What a shell reports for a command that a signal stopped (a sweep: 130 for SIGINT, 143 for SIGTERM)."""
    return 128 + int(signum)


class Terminated(Exception):
    """SIGTERM arrived; the process winds down as on Ctrl-C."""


class RunFailed(Exception):
    """The run cannot go on; the message names the missing process and step."""


def setup_logging(role: str) -> None:
    logging.basicConfig(
        level=os.environ.get("SFF_LOG_LEVEL", "INFO").upper(),
        format=f"%(asctime)s {role} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    # Which copy of sff this process runs (a launcher's children run the launcher's: see
    # sff.scenarios.launch.launcher.python_command).
    logging.getLogger("sff").debug("sff imported from %s", sys.modules["sff"].__path__[0])


_signal_sink: Callable[[int], None] | None = None


def interruption(signum: int) -> BaseException:
    """What a signal becomes in the main thread: KeyboardInterrupt for SIGINT, Terminated for SIGTERM."""
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated()


def _on_signal(signum: int, frame: object) -> None:
    if _signal_sink is not None:
        _signal_sink(signum)  # raised where the process waits, not inside a compiled or native call
        return
    raise interruption(signum)


def install_signal_handlers() -> None:
    """SIGTERM raises Terminated in the main thread, SIGINT KeyboardInterrupt; once the process
    has an inbox (``deliver_signals_to``), both are queued there instead."""
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)


def deliver_signals_to(sink: Callable[[int], None] | None) -> None:
    """Hand SIGINT and SIGTERM to ``sink`` (called in the main thread by the signal handler) rather
    than raising at whatever bytecode runs: an exception raised while numba unpickles or h5py
    writes comes out as a SystemError with a traceback. The sink must be reentrant
    (queue.SimpleQueue.put is)."""
    global _signal_sink
    _signal_sink = sink


def die_with_parent() -> None:
    """When started by the launcher, ask the kernel for SIGTERM if the launcher dies (Linux).

    The launcher puts its PID in SFF_PARENT_PID; if it is already gone, exit at once.
    """
    parent = os.environ.get(PARENT_ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):
        raise SystemExit("launcher already gone")


def id_list(ids, limit: int = 8) -> str:
    """Follower ids for a message a person reads: ``3, 5, 9``; a run of consecutive ids as
    ``301..400``; more than ``limit`` items as the first ones and ``and N more`` (a 1,000-follower
    run's message stays one line)."""
    ids = sorted(ids)
    parts: list[str] = []
    start = 0
    for n in range(1, len(ids) + 1):
        if n == len(ids) or ids[n] != ids[n - 1] + 1:
            first, last = ids[start], ids[n - 1]
            parts.append(str(first) if first == last else f"{first}, {last}" if last == first + 1 else f"{first}..{last}")
            start = n
    if len(parts) > limit:
        return ", ".join(parts[:limit]) + f" and {len(parts) - limit} more"
    return ", ".join(parts)
