"""A fork server for campaigns: warm processes for every point of a sweep (issue 27).

A cold point of a sweep starts five interpreters (a launcher, a plant, three agents), each importing
numpy, numba's compiled core, h5py, pydantic and Zenoh: seconds of a 10 s run's few seconds of
stepping. The zygote is one process that has imported all of it - and opened **no Zenoh session**:
a process must never fork after opening one (/work/shared/notes/ZENOH.md) - and forks each of a
point's processes on request, in milliseconds. A forked process is a fresh copy of the zygote, which
never ran a point: nothing of one point reaches the next, and no process that took part in a point
(completed, failed or degraded) is ever used again. It then runs the same ``sff`` command a cold
process would (``sff.scenarios.cli.main``), in its own session and process group, with the
environment, the working directory and the standard streams of the request, so its results are
bit for bit those of a cold run.

The protocol (a Unix socket of the zygote's, one connection per process): the client sends one
JSON request ``{"argv", "env", "cwd", "inputs", "cpu"}`` with the file descriptors for stdin,
stdout and stderr (``SCM_RIGHTS``) - ``inputs``, for a plant, is the scenario as its launcher read
it (``cli.PlantInputs``, pickled as for the early plant of ``scenarios.launch.early``; null: the
plant reads its file), ``cpu`` the CPU to pin the process to (null: none) -; the zygote answers
``{"pid": P}`` when it has forked, and ``{"exit": CODE}`` (``subprocess``'s returncode: negative
for a signal) when the process has ended. A connection that closes before its process has ended -
its launcher died - makes the zygote SIGTERM the process's group, as the kernel's parent-death
signal does for a cold one (``die_with_parent``).

``ForkedProcess`` is the client's handle, with the parts of ``subprocess.Popen`` the launcher and
the sweep use (pid, poll, wait, returncode, stdout). A launcher uses the zygote named by
``SFF_ZYGOTE`` in its environment for the processes it starts (``scenarios.launch.launcher``);
``sff sweep`` starts one for its points (``Zygote``), and so does each Dask worker.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

from sff.scenarios.launch.early import pickled, unpickled

ZYGOTE_ENV = "SFF_ZYGOTE"  # the socket of the zygote a launcher forks its processes from
READY_LINE = "SFF-ZYGOTE-READY"
MAX_MESSAGE_BYTES = 1 << 20  # a request: the argv, the environment and a plant's inputs (those of a larger scenario stay out)
READY_TIMEOUT_S = 120.0  # the zygote's imports (and numba's cache) on a busy machine
WAIT_LOOK_S = 0.25


# --------------------------------------------------------------------------
# the client
# --------------------------------------------------------------------------

def _send(sock: socket.socket, message: dict | bytes, fds: list[int] = ()) -> None:
    """One length-prefixed message (a dict, or its JSON already encoded)."""
    data = message if isinstance(message, bytes) else json.dumps(message).encode()
    payload = len(data).to_bytes(4, "big") + data
    if fds:
        socket.send_fds(sock, [payload], list(fds))
    else:
        sock.sendall(payload)


class Oversized(EOFError):
    """A message over MAX_MESSAGE_BYTES: the connection is not read further."""


class _Reader:
    """Length-prefixed JSON messages from a stream socket (and the descriptors sent with them)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self.buffer, self.fds = sock, b"", []

    def read(self) -> dict | None:
        """The next whole message, or None when it has not arrived yet (EOFError at the end)."""
        while True:
            if len(self.buffer) >= 4:
                size = int.from_bytes(self.buffer[:4], "big")
                if size > MAX_MESSAGE_BYTES:
                    raise Oversized(f"a message of {size} bytes, over the zygote's {MAX_MESSAGE_BYTES}")
                if len(self.buffer) >= 4 + size:
                    data, self.buffer = self.buffer[4:4 + size], self.buffer[4 + size:]
                    return json.loads(data)
            try:
                chunk, fds, _, _ = socket.recv_fds(self.sock, 65536, 8)
            except BlockingIOError:
                return None
            if not chunk:
                raise EOFError("the connection closed")
            self.buffer += chunk
            self.fds += fds


class ForkedProcess:
    """A process the zygote forked: what the launcher and the sweep use of ``subprocess.Popen``.

    The request is sent when the handle is made; its pid is read from the zygote's answer when it is
    first needed (or with the exit), so that a launcher sends all of a point's requests without
    waiting for each answer in turn (one round trip each held the last agent back by 30-50 ms).
    Reading ``pid`` may wait for that answer; a request the zygote refused, or a zygote that died
    before it answered, raises OSError there, and in the first ``poll`` or ``wait`` (then
    ``returncode`` is -SIGKILL: nothing runs)."""

    def __init__(self, sock: socket.socket, stdout) -> None:
        self._sock, self._reader = sock, _Reader(sock)
        self._pid: int | None = None
        self.stdout, self.returncode = stdout, None
        # Two threads may wait for it at once (the launcher's main thread polls the plant while
        # another waits for its exit): one reads the socket at a time, and the one that finds the
        # exit closes it - the other must not take the closed socket for a dead zygote.
        self._lock = threading.Lock()

    @property
    def pid(self) -> int:
        while self._pid is None:
            with self._lock:
                if self._pid is not None:
                    break
                if self.returncode is not None:
                    raise OSError("the zygote went before it forked")
                select.select([self._sock], [], [], WAIT_LOOK_S)
                try:
                    message = self._reader.read()
                except (EOFError, OSError):
                    self.returncode = -signal.SIGKILL
                    self._sock.close()
                    raise OSError("the zygote went before it forked") from None
                self._take(message)  # (OSError naming a refusal)
        return self._pid

    def _take(self, message: dict | None) -> None:
        """A message of the zygote's about this process (under the lock): its pid, its exit or a
        refusal."""
        while message is not None:
            if "pid" in message:
                self._pid = int(message["pid"])
            elif "exit" in message:
                self.returncode = int(message["exit"])
                self._sock.close()  # nothing more comes (whoever waits finds the returncode)
                return
            else:
                self.returncode = -signal.SIGKILL  # nothing was forked: there is nothing to wait for
                self._sock.close()
                raise OSError(f"the zygote did not fork: {message.get('error', message)}")
            try:
                message = self._reader.read()  # the exit may have come with the pid
            except (EOFError, OSError):
                return  # (the next read finds the end again)

    def _collect(self, timeout_s: float | None) -> None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.returncode is None:
            # (a wait without a deadline looks again every WAIT_LOOK_S: the other thread may have
            # taken the exit and closed the socket meanwhile)
            left = WAIT_LOOK_S if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                ready, _, _ = select.select([self._sock], [], [], left)
            except (OSError, ValueError):  # closed by the other thread, which has the exit code
                ready = [self._sock]
            with self._lock:
                if self.returncode is not None:
                    break
                if not ready:
                    if deadline is None:
                        continue
                    return
                try:
                    message = self._reader.read()
                except (EOFError, OSError):  # the zygote itself died: the process died with it
                    self.returncode = -signal.SIGKILL
                    break
                self._take(message)  # (OSError naming a refusal)
        with self._lock:
            self._sock.close()

    def poll(self) -> int | None:
        if self.returncode is None:
            self._collect(0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            self._collect(timeout)
        if self.returncode is None:
            raise subprocess.TimeoutExpired(["sff (forked)"], timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def fork(socket_path: str, argv: list[str], env: dict[str, str], stdout=None, stderr=None,
         cwd: str | None = None, inputs=None, cpu: int | None = None) -> ForkedProcess:
    """``sff ARGV`` forked from the zygote at socket_path. stdout / stderr: a file object or
    descriptor, ``subprocess.PIPE`` (stdout only: the handle's ``stdout`` reads it),
    ``subprocess.DEVNULL``, or None (this process's own); stdin is /dev/null. ``inputs``: an ``sff
    plant``'s scenario as its launcher read it (``cli.PlantInputs``), so that the plant does not
    read the file again (as the early plant of a cold ``sff run``: scenarios.launch.early; not sent
    where they would make the request larger than MAX_MESSAGE_BYTES). ``cpu``: the CPU the process
    is pinned to, before it runs anything (``launcher.pin``'s, for a cold child)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(socket_path)
    read_end = None
    close_after: list[int] = []

    def descriptor(stream, default: int) -> int:
        nonlocal read_end
        if stream is None:
            return default
        if stream == subprocess.PIPE:
            read_end, write_end = os.pipe()
            close_after.append(write_end)
            return write_end
        if stream == subprocess.DEVNULL:
            close_after.append(os.open(os.devnull, os.O_WRONLY))
            return close_after[-1]
        return stream if isinstance(stream, int) else stream.fileno()

    devnull = os.open(os.devnull, os.O_RDONLY)
    close_after.append(devnull)
    try:
        fds = [devnull, descriptor(stdout, 1), descriptor(stderr, 2)]
        request = {"argv": list(argv), "env": dict(env), "cwd": cwd or os.getcwd(), "inputs": pickled(inputs), "cpu": cpu}
        data = json.dumps(request).encode()
        if request["inputs"] is not None and len(data) > MAX_MESSAGE_BYTES:
            request["inputs"] = None  # a scenario this large: the plant reads its file, as a cold one
            data = json.dumps(request).encode()
        _send(sock, data, fds)
    finally:
        for fd in close_after:
            os.close(fd)
    sock.setblocking(False)
    return ForkedProcess(sock, os.fdopen(read_end, "rb", buffering=0) if read_end is not None else None)


class Zygote:
    """A zygote process of our own (``sff sweep``, a Dask worker): started, waited for until it has
    imported everything, and stopped with its socket removed."""

    def __init__(self) -> None:
        from sff.bus.process import PARENT_ENV
        from sff.scenarios.launch.children import child_environment, python_command

        self.directory = tempfile.mkdtemp(prefix="sff-zygote-")  # 0700: the socket is ours alone
        self.socket_path = os.path.join(self.directory, "socket")
        env = {**child_environment(), PARENT_ENV: str(os.getpid())}
        self.process = subprocess.Popen(python_command("sff.scenarios.launch.zygote", self.socket_path),
                                        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, env=env,
                                        start_new_session=True)
        ready, _, _ = select.select([self.process.stdout], [], [], READY_TIMEOUT_S)
        line = self.process.stdout.readline().decode(errors="replace") if ready else ""
        if not line.startswith(READY_LINE):
            self.close()
            raise OSError(f"the zygote did not start within {READY_TIMEOUT_S:g} s"
                          + (f" (exit code {self.process.poll()})" if self.process.poll() is not None else ""))

    def environment(self) -> dict[str, str]:
        """What a launcher's environment needs to fork its processes from this zygote."""
        return {ZYGOTE_ENV: self.socket_path}

    def fork(self, argv: list[str], env: dict[str, str], stdout=None, stderr=None, inputs=None) -> ForkedProcess:
        return fork(self.socket_path, argv, {**env, **self.environment()}, stdout=stdout, stderr=stderr, inputs=inputs)

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        self.process.stdout.close()
        with contextlib.suppress(OSError):
            os.unlink(self.socket_path)
        with contextlib.suppress(OSError):
            os.rmdir(self.directory)

    def __enter__(self) -> Zygote:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------
# the server
# --------------------------------------------------------------------------

def preload() -> None:
    """Import what a launcher, a plant and an agent import, and load numba's compiled core from
    its cache (never compile here: a launcher says so and compiles where it is needed)."""
    import h5py  # noqa: F401  the plant's results
    import scipy.integrate  # noqa: F401  the summary's finite-time estimate (0.3-0.4 s to import, at a run's end)
    import tqdm  # noqa: F401  the launcher's progress bar (10 ms at each point: it reads its package's metadata)
    import zenoh  # noqa: F401  imported, never opened: a session's threads must not meet a fork

    import sff.agents.process  # noqa: F401
    import sff.plant.process  # noqa: F401
    import sff.scenarios.cli
    import sff.scenarios.launch.launcher  # noqa: F401
    from sff.scenarios.spec.loader import load_scenario
    from sff.scenarios.spec.model import plant_settings

    sff.scenarios.cli.parser()  # each forked process parses its command line with it
    load_compiled_step(plant_settings(load_scenario("paper")))


def load_compiled_step(settings) -> None:
    """Load the compiled step of a plant's settings (plant.settings.PlantSettings) from numba's
    cache into this process, if it is there (never compile here: a launcher says so and compiles
    where it is needed)."""
    from sff.plant.core import PlantCore
    from sff.plant.stepper import numeric_core_is_cached

    if numeric_core_is_cached(settings.inertial):
        PlantCore(settings).warm_up()


def _child(request: dict, fds: list[int]) -> tuple[list[str], object]:
    """In the forked process: become the process the request asks for (a session of its own,
    its standard streams, environment and directory, default signal handlers); its argv and
    inputs (``fork``)."""
    os.setsid()
    if request.get("cpu") is not None:  # (one thread: those it starts inherit the mask)
        with contextlib.suppress(OSError, TypeError, ValueError):
            os.sched_setaffinity(0, {int(request["cpu"])})
    for target, fd in zip((0, 1, 2), fds):
        os.dup2(fd, target)
    for fd in set(fds):
        if fd > 2:
            os.close(fd)
    from sff.bus.process import PARENT_ENV

    env = dict(request["env"])
    env[PARENT_ENV] = str(os.getppid())  # the zygote: it ends the process if its launcher goes
    # The import path a cold interpreter would have: the request's PYTHONPATH first (a user's law
    # found there), then what is not the zygote's own PYTHONPATH.
    ours = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    theirs = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    sys.path[:] = theirs + [p for p in sys.path if p not in ours and p not in theirs]
    os.environ.clear()
    os.environ.update(env)
    os.chdir(request["cwd"])
    for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.argv = ["sff", *request["argv"]]
    return list(request["argv"]), unpickled(request.get("inputs"))


def serve(socket_path: str, parent: int) -> tuple[list[str], object] | None:
    """The zygote's loop: fork on each request, report each exit. Returns (in a forked process
    only) the argv and inputs that process is to run; the zygote itself returns None when stopped."""
    wake_read, wake_write = socket.socketpair()
    wake_read.setblocking(False)
    wake_write.setblocking(False)
    signal.set_wakeup_fd(wake_write.fileno())
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the select below
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is for the runs, not for us
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(socket_path)
    listener.listen(64)
    readers: dict[socket.socket, _Reader] = {}
    by_pid: dict[int, socket.socket] = {}
    of_connection: dict[socket.socket, int] = {}
    print(READY_LINE, flush=True)
    sys.stdout.flush()
    try:
        while not stopping:
            ready, _, _ = select.select([listener, wake_read, *readers], [], [], 1.0)
            for sock in ready:
                if sock is listener:
                    conn, _ = listener.accept()
                    conn.setblocking(False)
                    readers[conn] = _Reader(conn)
                elif sock is wake_read:
                    with contextlib.suppress(BlockingIOError):
                        wake_read.recv(4096)
                else:
                    command = _on_request(sock, readers, by_pid, of_connection)
                    if command is not None:  # the forked process: leave the loop, close what is the zygote's
                        for conn, pending in readers.items():
                            for fd in pending.fds:  # another request's descriptors, received before its whole JSON
                                with contextlib.suppress(OSError):
                                    os.close(fd)
                            conn.close()
                        listener.close()
                        signal.set_wakeup_fd(-1)
                        wake_read.close()
                        wake_write.close()
                        return command
            _reap(by_pid, of_connection)
            if os.getppid() != parent:
                break
    finally:
        if os.getpid() == _ZYGOTE_PID[0]:
            for pid in by_pid:  # stopped: the processes it forked go with it, as a launcher's do
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGTERM)
            with contextlib.suppress(OSError):
                os.unlink(socket_path)
    return None


_ZYGOTE_PID = [0]


def _on_request(conn, readers, by_pid, of_connection) -> tuple[list[str], object] | None:
    reader = readers[conn]
    try:
        request = reader.read()
    except Oversized as error:
        _answer(conn, {"error": str(error)}, readers, by_pid, of_connection)
        _drop(conn, readers, by_pid, of_connection)
        return None
    except (EOFError, OSError, ValueError):
        _drop(conn, readers, by_pid, of_connection)
        return None
    if request is None:
        return None
    fds, reader.fds = reader.fds, []
    if len(fds) != 3 or not isinstance(request.get("argv"), list):
        for fd in fds:
            os.close(fd)
        _answer(conn, {"error": "a request is {argv, env, cwd, inputs, cpu} with three descriptors"}, readers, by_pid,
                of_connection)
        return None
    if threading.active_count() > 1:  # never fork with threads of ours (a Zenoh session's would hang)
        for fd in fds:
            os.close(fd)
        _answer(conn, {"error": f"the zygote has {threading.active_count()} threads; it forks with one"}, readers,
                by_pid, of_connection)
        return None
    pid = os.fork()
    if pid == 0:
        return _child(request, fds)
    for fd in fds:
        os.close(fd)
    by_pid[pid] = conn
    of_connection[conn] = pid
    _answer(conn, {"pid": pid}, readers, by_pid, of_connection)
    return None


def _answer(conn, message: dict, readers, by_pid, of_connection) -> None:
    """Tell a client; one that has gone meanwhile (its launcher killed before the answer) is
    dropped, its process with it - the zygote and every other point's processes carry on."""
    try:
        conn.setblocking(True)
        _send(conn, message)
        conn.setblocking(False)
    except OSError:
        if conn in readers:
            _drop(conn, readers, by_pid, of_connection)


def _drop(conn, readers, by_pid, of_connection) -> None:
    """A client went: its process (if still running) gets SIGTERM, as from the parent-death signal."""
    readers.pop(conn, None)
    pid = of_connection.pop(conn, None)
    if pid is not None and pid in by_pid:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGTERM)
    conn.close()


def _reap(by_pid: dict, of_connection: dict) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        conn = by_pid.pop(pid, None)
        if conn is not None and of_connection.get(conn) == pid:
            with contextlib.suppress(OSError):
                conn.setblocking(True)
                _send(conn, {"exit": os.waitstatus_to_exitcode(status)})
                conn.setblocking(False)


def main(argv: list[str]) -> int:
    from sff.bus.process import PARENT_ENV

    _ZYGOTE_PID[0] = os.getpid()
    # It ends with the process that started it (a sweep, a Dask worker), looked at once a second:
    # not the kernel's parent-death signal, which follows the starting *thread* (a pool's may end first).
    parent = int(os.environ.get(PARENT_ENV) or os.getppid())
    if os.getppid() != parent:
        return 1
    preload()
    # What the zygote imported stays for good: a forked process's collections look at its own
    # objects only. (Its first gc.collect() before step 0 walked all of them: 0.1-0.2 s of holding
    # the GIL while the plant's first ping to it waited.)
    gc.collect()
    gc.freeze()
    forked = serve(argv[0], parent)
    if forked is None:
        return 0
    from sff.scenarios.cli import main as sff_main

    argv, inputs = forked
    code = sff_main(argv, inputs)
    _exit_now(code)


def _exit_now(code: int) -> None:
    """The end of a forked process, whose work is done and written: without the interpreter's
    teardown of the zygote's modules and objects, which touched (copied) their pages - 0.09 s for a
    launcher and 0.15 s for a plant, measured at each point's end (scenarios.cli.command does the
    same for its own, smaller, heap with gc.freeze)."""
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
