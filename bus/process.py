"""What every sff process does the same way: logging, signals, dying with its launcher."""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys

PR_SET_PDEATHSIG = 1
PARENT_ENV = "SFF_PARENT_PID"
READY_LINE = "SFF-PLANT-LISTENING"  # the plant's first line on stdout, with its endpoint
AGENT_READY_LINE = "SFF-AGENT-DECLARED"  # an agent process has imported, parsed and declared: its start-up work is done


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


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def install_signal_handlers() -> None:
    """SIGTERM raises Terminated in the main thread; SIGINT keeps raising KeyboardInterrupt."""
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
