"""``sff run``: start a plant and the agent processes on this machine, watch, stop.

Followers are grouped K to a process (``processes.followers_per_process``, default 1: one OS
process per follower). The launcher wires the bus along the formation's graph: every process
listens on an endpoint of its own and connects to the plant and to the processes of its
followers' graph neighbours, nothing else (``bus.session`` turns Zenoh's gossip off), so a
process's connections, threads and memory do not grow with N. With ``bus.topology = "star"``
the plant is a Zenoh router and the agents are its clients instead.

The launcher starts every process with ``subprocess`` in a process group of its own (so a
terminal's Ctrl-C reaches only the launcher), gives each the launcher's PID so the kernel ends
it if the launcher dies, sizes the thread pools of Zenoh and the numeric libraries for many
small processes on few cores, shows the plant's progress, and stops everything in stages
(SIGINT, SIGTERM, SIGKILL) whatever happens. The run directory is written before any process
starts.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import queue
import re
import secrets
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from sff.bus.auth import ENV, NONCE_ENV, RunKey, new_nonce
from sff.bus.inbox import Event, Inbox
from sff.bus.keys import Keys
from sff.bus.messages import MessageRejected, Progress
from sff.bus.process import (
    AGENT_READY_LINE,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_LAW_FAILED,
    EXIT_OK,
    PARENT_ENV,
    READY_LINE,
    RunStatus,
)
from sff.bus.session import AGENT_MAX_MESSAGE_BYTES, open_session
from sff.bus.session import close as close_session
from sff.plant.results import write_json_atomic
from sff.scenarios.launch.children import CLAIMED_ENV, child_command, child_environment
from sff.scenarios.launch.early import EarlyPlant
from sff.scenarios.launch.zygote import ZYGOTE_ENV, ForkedProcess, fork
from sff.scenarios.spec.checks import scenario_warnings
from sff.scenarios.spec.design import design_lines, formation_design
from sff.scenarios.spec.loader import ScenarioError, dump_scenario, load_scenario
from sff.scenarios.spec.schema import Scenario

STARTING_AT_ONCE = 2 * (os.cpu_count() or 1)  # agent processes in start-up at a time (start-up is CPU-bound)
# processes.pin_cpus = "auto" pins a run only where every process has a CPU of its own. Pinning a
# process per CPU was measured on 2 cores in December 2026 (alternated runs of one tree, medians):
# the paper's example with its four processes on the two CPUs ran 6-7 % faster unpinned (faster in
# 8 of 10 pairs, level in 1), paper-delay 7 % and ring10 5 %; earlier (before the agents stepped on
# their callback threads) pinned had been faster at N = 3 and 10, and slower at N = 100. Two
# processes that share a CPU wait for each other's Zenoh threads (a put wakes the transmit thread,
# which then takes the CPU: a put's wall time was 100 us pinned against 40 us unpinned) while the
# other CPU idles.
PLANT_READY_TIMEOUT_S = 30.0
STOP_GRACE_S = (5.0, 3.0, 2.0)  # after SIGINT, after SIGTERM, after SIGKILL
POLL_S = 0.1
FAULT_ACTION_TIMEOUT_S = 5.0


@dataclass
class Child:
    role: str  # "plant" or "agent-<id>"
    process: subprocess.Popen | ForkedProcess
    log_path: Path
    cpu: int | None = None  # the CPU it is pinned to (processes.pin_cpus)
    expected_exit: bool = False
    restart_of: int | None = None  # the follower a restart fault started it for

    def alive(self) -> bool:
        return self.process.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                os.killpg(self.process.pid, sig)
            except ProcessLookupError:
                pass

    def log_tail(self, lines: int = 8) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


@dataclass
class RunResult:
    exit_code: int
    run_dir: Path
    summary: dict = field(default_factory=dict)
    message: str = ""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ephemeral_port_range() -> tuple[int, int]:
    """The kernel's range of source ports for outgoing connections (low, high)."""
    try:
        low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999


_SYSTEM_RANDOM = secrets.SystemRandom()


def free_listen_port(taken: set[int], rng=_SYSTEM_RANDOM) -> int:
    """A free port below the kernel's ephemeral range, for an endpoint chosen now and bound later.

    A port picked from the ephemeral range (bind to port 0) can be taken, before its process binds
    it, as the source port of one of the hundreds of connections a large swarm opens; ports below
    that range are never handed out that way. ``taken`` holds the ports chosen already (they are
    free until their processes bind them, so a probe alone would hand them out twice)."""
    low, _ = ephemeral_port_range()
    for _ in range(200):
        port = rng.randrange(10000, max(10001, low))
        if port in taken:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        taken.add(port)
        return port
    return free_port()


def default_run_dir(scenario: Scenario) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{scenario.name}-{stamp}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    return path


SCENARIO_MAX_BYTES = AGENT_MAX_MESSAGE_BYTES - 2**20  # the agents fetch it in one message


CLAIM_FILE = ".sff-run"  # created exclusively by the run that takes a directory: the claim itself


def claim_run_dir(run_dir: Path, scenario_text: str) -> Path:
    """Make ``run_dir`` (and its logs/) for a new run and write the resolved scenario into it.

    The claim is atomic: the run that creates ``CLAIM_FILE`` in the directory (exclusively, as
    the kernel creates a file once) has it; of two runs started into one directory at once the
    other is refused, naming it. A directory that holds an earlier run is never reused (nothing of
    a run is ever overwritten); a path that cannot be a directory is bad input, named in one line."""
    run_dir = Path(run_dir)
    if len(scenario_text.encode()) > SCENARIO_MAX_BYTES:
        raise ScenarioError(f"the resolved scenario is {len(scenario_text.encode()) / 2**20:.1f} MiB (delay traces are "
                            f"written into it); the agents take at most {SCENARIO_MAX_BYTES / 2**20:.0f} MiB: shorten "
                            f"or resample the traces")
    if run_dir.exists() and not run_dir.is_dir():
        raise ScenarioError(f"--out {run_dir}: exists and is not a directory")
    taken = f"--out {run_dir}: already holds a run (or another run is starting there); choose another directory"
    if any((run_dir / name).exists() for name in ("results.h5", "summary.json", "results.h5.journal")):
        raise ScenarioError(taken)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(run_dir / CLAIM_FILE, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise ScenarioError(taken) from None
        with os.fdopen(fd, "w") as claim:
            claim.write(f"{os.getpid()}\n")
        (run_dir / "logs").mkdir(exist_ok=True)
        (run_dir / "scenario.toml").write_text(scenario_text)
    except OSError as error:
        raise ScenarioError(f"--out {run_dir}: cannot write the run there ({error.strerror or error})") from None
    return run_dir


def prepare_run_dir(scenario: Scenario, out: Path | None) -> Path:
    return claim_run_dir(Path(out) if out is not None else default_run_dir(scenario), dump_scenario(scenario))


def cpu_assignment(setting: bool | str, followers: int, hosts: int, cpus: list[int]) -> list[int] | None:
    """The CPU of the plant and of each agent process (the plant first), or None for no pinning.

    With a CPU per process the threads of a process stay on one core and keep its caches warm
    between the messages of a step, instead of following the scheduler from core to core; "auto"
    pins only then (``hosts + 1`` processes, at most one per CPU). ``True`` pins round robin
    whatever the count."""
    if len(cpus) < 2 or setting is False or (setting == "auto" and hosts + 1 > len(cpus)):
        return None
    return [cpus[0]] + [cpus[(h + 1) % len(cpus)] for h in range(hosts)]


def process_start_time() -> float:
    """When this process started (Unix time), from the kernel's record (clock ticks since boot in
    /proc/self/stat): the interpreter's own start-up and imports count. Now where there is none."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        return time.time() - (time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError, AttributeError):
        return time.time()


def runs_directory() -> Path:
    return Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()) / "sff-runs"


class RunsHere:
    """The sff runs on this machine: each launcher holds a lock (flock) on a file of its own under
    ``runs_directory()`` while its run lasts; the kernel drops it with the process, so a killed
    launcher never counts. processes.pin_cpus = "auto" pins only while a run is the only one:
    measured on 2 cores, two paper runs side by side made 812 steps/s together with both pinned
    to the same CPUs, 812 with one pinned and one not, 905 with neither pinned (medians of 3)."""

    def __init__(self, directory: Path | None = None) -> None:
        self.directory = directory or runs_directory()
        self._fd: int | None = None
        self._path: Path | None = None

    def enter(self) -> None:
        """Count this run (before looking at the others: two runs that start together see each other)."""
        try:
            self.directory.mkdir(mode=0o1777, parents=True, exist_ok=True)
            path = self.directory / f"run-{os.getpid()}-{secrets.token_hex(4)}"
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            return
        self._fd, self._path = fd, path

    def others(self) -> int:
        """How many other runs hold their file (a file nobody holds is a dead run's: removed)."""
        count = 0
        try:
            paths = [p for p in self.directory.iterdir() if p != self._path and p.name.startswith("run-")]
        except OSError:
            return 0
        for path in paths:
            try:
                fd = os.open(path, os.O_RDWR)
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                count += 1  # held: that run is on
            else:
                with contextlib.suppress(OSError):
                    path.unlink()
            finally:
                os.close(fd)
        return count

    def leave(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                self._path.unlink()
            os.close(self._fd)
            self._fd = None


def placement(setting: bool | str, followers: int, hosts: int, runs: RunsHere) -> list[int] | None:
    """The run's CPUs (``cpu_assignment``): "auto" pins only when no other sff run is on this
    machine (``RunsHere``); ``true`` pins whatever runs beside it."""
    if setting == "auto" and runs.others():
        return None
    return cpu_assignment(setting, followers, hosts, usable_cpus())


def unpin(pid: int, cpus: list[int]) -> None:
    """Let every thread of a process run on ``cpus`` again."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return
    for tid in tasks:
        with contextlib.suppress(OSError, ValueError):
            os.sched_setaffinity(int(tid), cpus)


def usable_cpus() -> list[int]:
    """The CPUs this process may run on (its children are pinned among them)."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def pin(process: subprocess.Popen, cpu: int | None) -> None:
    """Pin a child that has just started (it is still importing, with one thread: the threads it
    starts later inherit the mask). A child that has already exited is left to the launcher."""
    if cpu is not None:
        with contextlib.suppress(OSError):  # gone already, or not ours to pin
            os.sched_setaffinity(process.pid, {cpu})


def start_child(role: str, args: list[str], log_path: Path, stdout=None, run_key: RunKey | None = None,
                cpu: int | None = None, extra_env: dict[str, str] | None = None,
                early: EarlyPlant | None = None, plant_inputs=None) -> Child:
    """``sff ARGS`` as a child of this launcher: forked from a campaign's zygote, the ``early`` plant
    process given its command (``scenarios.launch.early``; the plant, with stdout a pipe), or a new
    interpreter. ``plant_inputs``: the plant's scenario as read here (``cli.PlantInputs``), which a
    forked or early plant takes instead of reading its file again."""
    env = {**child_environment(), PARENT_ENV: str(os.getpid()), **(run_key.environment() if run_key is not None else {}),
           **(extra_env or {})}
    log = open(log_path, "ab")
    try:
        zygote = os.environ.get(ZYGOTE_ENV)
        process = None
        if zygote:  # a campaign's warm processes: forked from its zygote, imports done (scenarios.launch.zygote)
            process = fork(zygote, args, env, stdout=stdout if stdout is not None else log, stderr=log,
                           inputs=plant_inputs, cpu=cpu)  # (pinned as it is forked: its pid is not awaited here)
        elif early is not None and stdout == subprocess.PIPE:
            process = early.become(args, env, log_path, plant_inputs)
        if process is None:
            process = subprocess.Popen(
                child_command(*args),
                stdin=subprocess.DEVNULL,
                stdout=stdout if stdout is not None else log,
                stderr=log,
                env=env,
                start_new_session=True,
            )
    finally:
        log.close()
    if not isinstance(process, ForkedProcess):
        pin(process, cpu)
    return Child(role, process, log_path, cpu)


def wait_for_ready_line(child: Child, timeout_s: float) -> str:
    """The plant prints one line when it listens; read it with a bounded wait."""
    deadline = time.monotonic() + timeout_s
    out = child.process.stdout
    buffer = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([out], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        chunk = os.read(out.fileno(), 4096)
        if not chunk:
            break
        buffer += chunk
        for line in buffer.decode(errors="replace").splitlines():
            if line.startswith(READY_LINE):
                return line.split(maxsplit=1)[1].strip()
    child.process.poll()
    raise PlantDidNotStart(child, timeout_s)


class PlantDidNotStart(Exception):
    """The plant exited (or hung) before it listened; the message is the reason its log gives."""

    def __init__(self, child: Child, timeout_s: float) -> None:
        code = child.process.returncode
        said = [line.strip() for line in child.log_tail(20).splitlines() if line.strip()]
        reason = next((line for line in reversed(said) if "error" in line.lower()), said[-1] if said else "")
        what = f"exited ({describe_exit(code)})" if code is not None else f"did not listen within {timeout_s:g} s"
        super().__init__(f"the plant {what} before the run started: {reason}".rstrip(": "))
        self.bad_input = code == 2


def stop_all(children: list[Child]) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, each to the children still alive, with a grace period
    (a frozen child is thawed first, or it could not act on the first two)."""
    for c in children:
        c.signal(signal.SIGCONT)
    for sig, grace in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), STOP_GRACE_S):
        living = [c for c in children if c.alive()]
        if not living:
            return
        for c in living:
            c.signal(sig)
        deadline = time.monotonic() + grace
        for c in living:
            try:
                c.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def agent_groups(follower_ids: list[int], followers_per_process: int) -> list[list[int]]:
    """The followers of each agent process: K at a time in the scenario's order, the last process
    taking what is left (``sff certs --followers-per-process`` writes a config per group)."""
    k, ids = followers_per_process, list(follower_ids)
    return [ids[n : n + k] for n in range(0, len(ids), k)]


class Launcher:
    def __init__(
        self,
        scenario: Scenario,
        run_dir: Path,
        listen: str | None = None,
        bare: bool = False,
        show_progress: bool = True,
        zenoh_config: Path | None = None,
        started_at: float | None = None,
        early_plant: EarlyPlant | None = None,
    ) -> None:
        self.scenario = scenario
        self.early_plant = early_plant  # the plant's process, importing since sff run began (scenarios.launch.early)
        self.started_at = time.time() if started_at is None else started_at  # Unix time: summary's startup_s
        self.zenoh_args = [] if zenoh_config is None else ["--zenoh-config", str(Path(zenoh_config).resolve())]
        self.zenoh_config = zenoh_config
        self.run_dir = run_dir
        self.listen = listen
        self.bare = bare
        self.show_progress = show_progress
        name = re.sub(r"[^A-Za-z0-9_-]", "-", scenario.name)[:40]
        self.run_id = f"{name}-{secrets.token_hex(4)}"
        self.keys = Keys(self.run_id)
        # Every process of the run signs with this key (bus.auth): SFF_RUN_KEY if set, else a fresh one,
        # bound to the run instance's nonce, which the launcher draws and hands the plant.
        self.nonce = new_nonce()
        self.run_key = (RunKey.from_environment() if os.environ.get(ENV) else RunKey.generate()).bound(self.nonce)
        self.faults_asked: dict[str, dict] = {}  # fault name ("<n>-<phase>") -> its request
        # What the launcher itself knows of the run, for the summary of a plant that died before it
        # wrote its own: the faults it carried out (as the plant's ``fault`` events), the newest
        # Progress and when it came, when the plant started and when it was found gone (monotonic).
        self.fault_events: list[dict] = []
        self.last_progress: tuple[Progress, float] | None = None
        self.plant_started_at: float | None = None
        self.plant_gone_at: float | None = None
        self.children: list[Child] = []
        self.plant: Child | None = None
        self.lock = threading.Lock()  # guards self.children against the fault queryable's thread
        self.fault_requests: queue.SimpleQueue = queue.SimpleQueue()
        self.endpoint = ""
        ids, k = scenario.follower_ids, scenario.processes.followers_per_process
        self.hosts = agent_groups(ids, k)  # the followers of each agent process
        self.host_of = {fid: h for h, group in enumerate(self.hosts) for fid in group}
        self.host_listen: list[str] = []
        self.stepping = False  # a progress message has come: step 0 has begun
        self.law_failed = False  # a follower's law raised (its agent exited EXIT_LAW_FAILED)
        self.runs_here = RunsHere()
        self.runs_here.enter()
        self.cpus = placement(scenario.processes.pin_cpus, len(ids), len(self.hosts), self.runs_here)
        self._next_placement_look = 0.0

    def _cpu(self, host: int | None) -> int | None:
        """The CPU of the plant (host None) or of agent process ``host``, if the run pins."""
        return None if self.cpus is None else self.cpus[0 if host is None else host + 1]

    def run(self) -> RunResult:
        try:
            return self._run()
        except PlantDidNotStart as failure:
            if failure.bad_input:  # the plant refused what it was given (an endpoint, a config): bad input
                raise ScenarioError(str(failure)) from None
            return RunResult(EXIT_FAILED, self.run_dir, {}, str(failure))
        except KeyboardInterrupt:
            return self._interrupted()
        finally:
            stop_all(self.children)
            self.runs_here.leave()

    def _start(self) -> str:
        logs = self.run_dir / "logs"
        listen = self.listen or f"tcp/127.0.0.1:{free_port()}"
        plant_args = ["plant", str(self.run_dir / "scenario.toml"), "--run-id", self.run_id, "--listen", listen,
                      "--out", str(self.run_dir)] + (["--bare"] if self.bare else []) + self.zenoh_args
        self.plant = start_child("plant", plant_args, logs / "plant.log", stdout=subprocess.PIPE, run_key=self.run_key,
                                 cpu=self._cpu(None), extra_env={NONCE_ENV: self.nonce.hex(),
                                                                 CLAIMED_ENV: str(self.run_dir.resolve())},
                                 early=self.early_plant, plant_inputs=self._plant_inputs())
        self.children.append(self.plant)
        self.plant_started_at = time.monotonic()
        # The plant's endpoint is ours to choose, so the first agents start with the plant, not after
        # it: they import while it does, retry their connections until it listens and wait for its
        # scenario queryable (agents.handshake). The rest follow as those are done.
        connect = listen.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")
        self.endpoint = connect
        star = self.scenario.bus.topology == "star"
        taken: set[int] = set()
        self.host_listen = [] if star else [f"tcp/127.0.0.1:{free_listen_port(taken)}" for _ in self.hosts]
        pending = list(range(len(self.hosts)))
        starting: dict[int, Child] = {}
        if self.show_progress and len(pending) > STARTING_AT_ONCE:  # a large swarm takes seconds to start
            print(f"sff: starting {len(pending)} agent processes, {STARTING_AT_ONCE} at a time...",
                  file=sys.stderr, flush=True)
        self._start_next_agents(pending, starting, logs)
        wait_for_ready_line(self.plant, PLANT_READY_TIMEOUT_S)
        self._start_agents(pending, starting, logs)
        return connect

    def _plant_inputs(self):
        """What a plant forked from a campaign's zygote or the early plant would make of the run's
        scenario.toml (``cli.plant_inputs_of`` of the scenario it was written from), or None: a
        plant started cold, or - never seen - a failure, which the plant's own reading of the file
        then reports."""
        early = self.early_plant is not None and self.early_plant.process is not None
        if not early and not os.environ.get(ZYGOTE_ENV):
            return None
        from sff.scenarios.cli import plant_inputs_of

        try:
            return plant_inputs_of(self.scenario)
        except Exception:  # the plant reads the file itself and says what is wrong
            return None

    def _start_next_agents(self, pending: list[int], starting: dict[int, Child], logs: Path) -> None:
        """Start the next agent processes of ``pending`` until STARTING_AT_ONCE are starting
        (``starting``: by the descriptor of their stdout)."""
        started = False
        while pending and len(starting) < STARTING_AT_ONCE:
            h = pending.pop(0)
            role = self._role(h)
            child = start_child(role, self._agent_args(h), logs / f"{role}.log", stdout=subprocess.PIPE,
                                run_key=self.run_key, cpu=self._cpu(h))
            self.children.append(child)
            starting[child.process.stdout.fileno()] = child
            started = True
        if started:  # (after the lot: a forked process's pid is known once the zygote has forked it)
            self._write_process_table(self.endpoint)

    def _start_agents(self, pending: list[int], starting: dict[int, Child], logs: Path) -> None:
        """Start the agent processes a few at a time: start-up (imports, the scenario, the
        session) is CPU-bound, and a hundred at once on two cores starve each other's Zenoh
        threads. The next starts when one has printed its AGENT_READY_LINE (or ended)."""
        deadline = time.monotonic() + self.scenario.sim.startup_timeout_s
        while pending or starting:
            self._start_next_agents(pending, starting, logs)
            if time.monotonic() > deadline or not self.plant.alive():
                break  # the plant's own start-up timeout (or its exit) reports what is missing
            ready, _, _ = select.select(list(starting), [], [], POLL_S)
            for fd in ready:
                chunk = os.read(fd, 4096)
                if not chunk or AGENT_READY_LINE.encode() in chunk:  # declared, or ended (EOF)
                    starting.pop(fd).process.stdout.close()
        for child in starting.values():
            child.process.stdout.close()

    def _role(self, host: int) -> str:
        group = self.hosts[host]
        return f"agent-{group[0]}" if len(group) == 1 else f"agents-{group[0]}-{group[-1]}"

    def _agent_args(self, host: int) -> list[str]:
        """Agent process ``host``: its followers, and the endpoints it connects to: the plant's,
        and (graph topology) those of the earlier processes that host a graph neighbour."""
        sc = self.scenario
        args = ["agent", "--run-id", self.run_id, "--connect", self.endpoint,
                "--lease-s", str(sc.bus.lease_s), "--startup-timeout-s", str(sc.sim.startup_timeout_s)]
        for fid in self.hosts[host]:
            args += ["--id", str(fid)]
        if sc.bus.topology == "star":
            args += ["--mode", "client"]
        else:
            neighbours = {j for fid in self.hosts[host] for j, _ in sc.neighbours(fid)}
            for h in sorted({self.host_of[j] for j in neighbours}):
                if h < host:
                    args += ["--connect", self.host_listen[h]]
            args += ["--listen", self.host_listen[host]]
        return args + (["--bare"] if self.bare else []) + self.zenoh_args

    def _agent(self, fid: int) -> Child | None:
        """The process (the newest, after restarts) that hosts follower fid."""
        role = self._role(self.host_of[fid])
        matches = [c for c in self.children if c.role == role]
        return matches[-1] if matches else None

    def _on_fault(self, query) -> None:
        """The plant reached a scheduled fault's step: have the main thread carry it out, then
        answer. (Processes are started from the main thread only: a child's parent-death signal
        follows the thread that started it, and Zenoh's threads come and go.)"""
        key = str(query.key_expr)
        challenge = self.run_key.allows(query)
        if challenge is None:
            return  # only the run's plant has a fault carried out
        name = key.rsplit("/", 1)[-1]
        number, _, phase = name.partition("-")
        if not number.isascii() or not number.isdigit() or int(number) >= len(self.scenario.faults):
            return
        with self.lock:  # each fault is carried out once: a repeated (replayed) query gets the same answer
            request = self.faults_asked.get(name)
            first = request is None
            if first:
                request = self.faults_asked[name] = {"number": int(number), "fault": self.scenario.faults[int(number)],
                                                     "phase": phase, "done": threading.Event(), "action": ""}
        if first:
            self.fault_requests.put(request)
            self.inbox.post(Event("fault", name))
        if request["done"].wait(FAULT_ACTION_TIMEOUT_S):
            self.run_key.reply(query, key, json.dumps({"executed_wall_time": request["executed_wall_time"],
                                                       "action": request["action"]}).encode(), challenge)

    def _run_fault_requests(self) -> None:
        while not self.fault_requests.empty():
            request = self.fault_requests.get_nowait()
            with self.lock:
                request["action"] = self._apply_fault(request["fault"], request["phase"])
            request["executed_wall_time"] = time.time()
            self._record_fault(request)
            request["done"].set()

    def _record_fault(self, request: dict) -> None:
        """The fault just carried out, as the plant's event log has it (``plant.lockstep``): the
        summary of a plant that died keeps it (the plant's own log died with it)."""
        from sff.plant.report import fault_phases
        from sff.scenarios.spec.model import plant_settings

        due = next(f for f in fault_phases(plant_settings(self.scenario))
                   if (f["index"], f["phase"]) == (request["number"], request["phase"]))
        self.fault_events.append({"event": "fault", **due, "wall_time": request["executed_wall_time"],
                                  "executed_wall_time": request["executed_wall_time"], "action": request["action"],
                                  "recorded_by": "launcher"})

    def _apply_fault(self, fault, phase: str) -> str:
        if fault.kind == "kill_plant":
            self.plant.expected_exit = True
            self.plant.signal(signal.SIGKILL)
            self.plant_gone_at = time.monotonic()  # it stepped until now (it waited for this answer)
            return "SIGKILL plant"
        child = self._agent(fault.follower)
        if fault.kind == "restart":
            if child is not None and child.alive():
                return f"follower {fault.follower} is running; not restarted"
            host = self.host_of[fault.follower]
            role = self._role(host)
            n = sum(1 for c in self.children if c.role == role)
            log_path = self.run_dir / "logs" / f"{role}.restart-{n}.log"
            child = start_child(role, self._agent_args(host), log_path, run_key=self.run_key, cpu=self._cpu(host))
            child.restart_of = fault.follower
            self.children.append(child)
            self._write_process_table(self.endpoint)
            return f"started a new process for follower {fault.follower}"
        if child is None or not child.alive():
            return f"follower {fault.follower} is not running"
        if fault.kind == "kill":
            child.expected_exit = True
            child.signal(signal.SIGKILL)
            return f"SIGKILL follower {fault.follower}"
        child.signal(signal.SIGSTOP if phase == "start" else signal.SIGCONT)
        return f"{'SIGSTOP' if phase == 'start' else 'SIGCONT'} follower {fault.follower}"

    def _write_process_table(self, endpoint: str) -> None:
        """processes.json: who runs where, for users (and tests) who want to signal one of them."""
        table = {"launcher": os.getpid(), "run_id": self.run_id, "endpoint": endpoint,
                 "endpoints": {self._role(h): ep for h, ep in enumerate(self.host_listen)},
                 "processes": {c.role: c.process.pid for c in self.children},
                 "cpus": {c.role: c.cpu for c in self.children if c.cpu is not None},
                 "followers": {self._role(h): group for h, group in enumerate(self.hosts)},
                 "all": [c.process.pid for c in self.children]}
        write_json_atomic(self.run_dir / "processes.json", table)

    def _run(self) -> RunResult:
        connect = self._start()
        from tqdm import tqdm  # here: the plant is starting meanwhile


        steps = self.scenario.sim.steps
        session = open_session(connect=[connect], lease_s=self.scenario.bus.lease_s, zenoh_config=self.zenoh_config)
        inbox = self.inbox = Inbox(run_key=self.run_key)
        try:
            sub = session.declare_subscriber(self.keys.progress, inbox.messages("progress"))
            faults = session.declare_queryable(self.keys.fault_all, self._on_fault)
            threading.Thread(target=self._wake_when_the_plant_exits, daemon=True).start()
            bar = tqdm(total=steps, unit="step", disable=not self.show_progress, dynamic_ncols=True,
                       desc=self.scenario.name, mininterval=0.25, file=sys.stderr)
            failure = self._watch(inbox, bar)
            bar.close()
            sub.undeclare()
            faults.undeclare()
        finally:
            close_session(session)
        return self._conclude(failure)

    def _wake_when_the_plant_exits(self) -> None:
        """Wake ``_watch`` the moment the plant exits, rather than at its next look (POLL_S)."""
        self.plant.process.wait()
        self.inbox.post(Event("exited", "plant", authentic=False))  # nothing to read: _watch sees the plant gone

    def _watch(self, inbox: Inbox, bar) -> str | None:
        """Follow progress until the plant exits; the first unexpected child exit is a failure."""
        total_sim_s = self.scenario.sim.duration_s
        failure = None
        while self.plant.alive():
            event = inbox.get(time.monotonic() + POLL_S)
            if event is not None and event.kind == "fault":
                self._run_fault_requests()
            elif event is not None and event.authentic:
                try:
                    p = Progress.decode(event.payload)
                except MessageRejected:
                    continue
                self.stepping = True
                self.last_progress = (p, time.monotonic())
                bar.update(max(0, p.step - bar.n))
                rtf = p.time_s / max(1e-9, p.stepping_time_s)  # stepping only, start-up excluded
                bar.set_postfix_str(f"t={p.time_s:.1f}/{total_sim_s:g} s, RTF {rtf:.1f}x", refresh=False)
            self._unpin_beside_another_run()
            with self.lock:
                agents = [c for c in self.children if c is not self.plant and not c.expected_exit]
            for child in agents:
                if not child.alive() and child.process.returncode == EXIT_LAW_FAILED and failure is None:
                    # A follower's law raised: the run is not that law's result, so it stops now
                    # (the plant writes what it has), with the agent's line and the traceback, once.
                    self.law_failed = True
                    failure = f"{child.log_tail(lines=200).strip()}\n(see {child.log_path})"
                    self.plant.signal(signal.SIGINT)
                elif not child.alive() and child.process.returncode != 0 and failure is None:
                    failure = (f"{child.role} process ended ({describe_exit(child.process.returncode)}) while the run "
                               f"was going; see {child.log_path}:\n{child.log_tail()}")
                    if bar.n == 0 and not self.stepping:
                        return failure  # before step 0 the run cannot start without it: stop now
        if self.plant_gone_at is None:
            self.plant_gone_at = time.monotonic()
        return failure

    def _unpin_beside_another_run(self) -> None:
        """processes.pin_cpus = "auto": once another sff run is on this machine, this one's processes
        run on every CPU again (looked at once a second)."""
        now = time.monotonic()
        if self.cpus is None or self.scenario.processes.pin_cpus != "auto" or now < self._next_placement_look:
            return
        self._next_placement_look = now + 1.0
        if not self.runs_here.others():
            return
        cpus = usable_cpus()
        with self.lock:
            self.cpus = None
            for child in self.children:
                child.cpu = None
                if child.alive():
                    unpin(child.process.pid, cpus)
            self._write_process_table(self.endpoint)

    def _conclude(self, failure: str | None) -> RunResult:
        # Agents exit on the plant's Stop; give them the grace period, then stop the rest.
        deadline = time.monotonic() + STOP_GRACE_S[0]
        for child in [c for c in self.children if c is not self.plant and c.alive()]:
            try:
                child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.expected_exit = True  # still running after the run ended (e.g. a restart still starting)
        stop_all(self.children)
        code = self.plant.process.returncode
        summary_path = self.run_dir / "summary.json"
        if code not in (EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED) or not summary_path.exists():
            failure = failure or f"the plant process ended ({describe_exit(code)}); see {self.plant.log_path}"
            self._write_summary_for_dead_plant(failure)
        summary = json.loads(summary_path.read_text())
        summary.update(self._timings(summary))
        write_json_atomic(summary_path, summary)
        self._excuse_late_restarts(summary)
        if summary.get("status") == RunStatus.COMPLETED and failure is None:
            for child in self.children[1:]:
                if child.process.returncode != 0 and not child.expected_exit:
                    failure = f"{child.role} process ended ({describe_exit(child.process.returncode)}); see {child.log_path}"
        if summary.get("status") in (RunStatus.COMPLETED, RunStatus.DEGRADED) and failure is not None:
            # The plant finished, but a process of ours died on the way (not a scheduled fault):
            # the result is a degraded one, and the summary says so (exit 1), with what the plant saw.
            plant_said = summary.get("error")
            summary.update(status=RunStatus.DEGRADED, error=failure + (f"\nplant: {plant_said}" if plant_said else ""))
            write_json_atomic(summary_path, summary)
        if summary.get("status") == RunStatus.INTERRUPTED and failure is not None and (self.law_failed or not self.stepping):
            # stopped by the launcher because a process died during start-up, or a law raised: a failure
            summary.update(status=RunStatus.FAILED, error=failure)
            write_json_atomic(summary_path, summary)
        if summary.get("status") == RunStatus.INTERRUPTED and failure is None:
            return RunResult(EXIT_INTERRUPTED, self.run_dir, summary, "interrupted; the completed steps are in the run directory")
        if summary.get("status") != RunStatus.COMPLETED or failure:
            message = failure or summary.get("error") or "the run failed"
            if summary.get("error") and failure and summary["error"] not in failure:
                message = f"{failure}\nplant: {summary['error']}"
            return RunResult(EXIT_FAILED, self.run_dir, summary, message)
        return RunResult(EXIT_OK, self.run_dir, summary, "")

    def _timings(self, summary: dict) -> dict:
        """What the run cost beside its steps (wall time, s): ``startup_s`` from the start of
        ``sff run`` (of ``run_scenario`` through the API) to step 0, ``shutdown_s`` from the end of
        the last step until every process of the run had exited (``sff bench --startup``)."""
        step0 = summary.get("step0_wall_time")
        if step0 is None:
            return {}
        return {"startup_s": step0 - self.started_at,
                "shutdown_s": time.time() - (step0 + summary.get("stepping_time_s", 0.0))}

    def _excuse_late_restarts(self, summary: dict) -> None:
        """A process started by a restart fault that the end of the run cut off before its follower
        was back (no ``rejoined_at_step`` in the summary) leaves with an error of its own (the plant
        went away while it started): that is not a failure of the run."""
        rejoined = {f.get("follower") for f in summary.get("faults", []) if f.get("kind") == "restart"
                    and f.get("rejoined_at_step") is not None}
        for child in self.children:
            if child.restart_of is not None and child.restart_of not in rejoined and not child.alive():
                child.expected_exit = True

    def _write_summary_for_dead_plant(self, error: str, status: RunStatus = RunStatus.FAILED) -> None:
        """The plant died before it wrote summary.json: the same report, from what results.h5 holds
        (every completed step, after the journal's recovery) and what the launcher saw: the faults
        it carried out, and the times (the stepping time: the newest Progress's, and the wall
        time from it until the plant was gone - it stepped until then)."""
        from sff.plant.recorder import recover
        from sff.plant.report import write_run_report
        from sff.scenarios.spec.model import plant_settings

        results = self.run_dir / "results.h5"
        recovered = recover(results) if results.exists() else 0
        gone_at = self.plant_gone_at if self.plant_gone_at is not None else time.monotonic()
        stepping_time_s = 0.0
        if self.last_progress is not None:
            progress, received_at = self.last_progress
            stepping_time_s = progress.stepping_time_s + max(0.0, gone_at - received_at)
        wall_time_s = gone_at - self.plant_started_at if self.plant_started_at is not None else 0.0
        write_run_report(self.run_dir, plant_settings(self.scenario), status, error,
                         wall_time_s=wall_time_s, stepping_time_s=stepping_time_s,
                         extra={"steps_recovered_from_journal": recovered},
                         warnings=scenario_warnings(self.scenario), events=self.fault_events)

    def _interrupted(self) -> RunResult:
        """Ctrl-C: ask the plant to stop after its current step; it writes what it has."""
        if self.plant is not None:
            self.plant.signal(signal.SIGINT)
            try:
                self.plant.process.wait(timeout=STOP_GRACE_S[0])
            except subprocess.TimeoutExpired:
                pass
        stop_all(self.children)
        summary_path = self.run_dir / "summary.json"
        if self.plant is not None and not summary_path.exists():
            self._write_summary_for_dead_plant("interrupted before the plant wrote its summary", RunStatus.INTERRUPTED)
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        return RunResult(EXIT_INTERRUPTED, self.run_dir, summary, "interrupted; the completed steps are in the run directory")


def compile_numeric_core(scenario: Scenario) -> None:
    """Compile the plant's kernels here, saying so, when numba's cache does not hold them yet
    (a fresh install): otherwise the progress bar would sit at 0 for half a minute."""
    from sff.plant import numeric_core_is_cached

    if not numeric_core_is_cached(scenario.inertial):
        from sff.plant.core import PlantCore
        from sff.scenarios.spec.model import plant_settings

        print("sff: compiling the numeric core once, about 30 s (numba keeps it for every later run)...",
              file=sys.stderr, flush=True)
        PlantCore(plant_settings(scenario)).warm_up()


def check_laws(scenario: Scenario) -> None:
    """Every law the scenario names imports here, with the law's methods (a user's "module:Class" that
    does not is refused before anything starts; the agents import it again in their processes)."""
    from sff.agents.law import LawError, law_class

    for name in dict.fromkeys([scenario.controller.law, *(f.law for f in scenario.follower if f.law)]):
        try:
            law_class(name)
        except LawError as error:
            raise ScenarioError(f"{scenario.name}: controller.law: {error}") from None


def check_listen(endpoint: str) -> None:
    """``sff run --listen``: an endpoint Zenoh can parse, and for TCP a port free to listen on -
    refused before anything starts (ScenarioError), not after a plant that could not listen."""
    from sff.bus.session import SessionError, session_config

    try:
        session_config(listen=[endpoint])
    except SessionError as error:
        raise ScenarioError(f"--listen {endpoint}: {error}") from None
    match = re.fullmatch(r"tcp/(\[?[0-9A-Za-z.:-]+?\]?):(\d+)", endpoint)
    if match is None or match[2] == "0":
        return
    host, port = match[1].strip("[]"), int(match[2])
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, port))
        except OSError as error:
            raise ScenarioError(f"--listen {endpoint}: cannot listen there ({error.strerror or error})") from None


def check_run_zenoh_config(path: Path, lease_s: float) -> None:
    """A Zenoh config for every process of ``sff run``: it must load, and list no endpoints (the
    launcher chooses each process's). Raises ScenarioError."""
    from sff.bus.session import SessionError, session_config

    try:
        conf = session_config(lease_s=lease_s, zenoh_config=path)
    except SessionError as error:
        raise ScenarioError(str(error)) from None
    for key in ("listen/endpoints", "connect/endpoints"):
        if conf.get_json(key) != "[]":
            raise ScenarioError(f"--zenoh-config {path} lists {key} ({conf.get_json(key)}): sff run chooses every "
                                f"process's endpoints; use sff plant / sff agent to set them")


def run_scenario(
    ref: str | Path,
    overrides: list[str] | None = None,
    out: Path | None = None,
    listen: str | None = None,
    bare: bool = False,
    show_progress: bool = True,
    figures: bool = True,
    faults: list[str] | None = None,
    zenoh_config: Path | None = None,
    label: str | None = None,
    started_at: float | None = None,
    early_plant: EarlyPlant | None = None,
) -> RunResult:
    """Load, prepare, launch, and (unless bare) draw the figures. Raises ScenarioError on bad input.
    ``label``: how the figures and ``sff compare`` name the run (the scenario's ``label``);
    ``started_at``: when the run was asked for (Unix time; default now), for summary.json's startup_s;
    ``early_plant``: a plant process started before this call (``sff run``; scenarios.launch.early)."""
    started_at = time.time() if started_at is None else started_at
    if label is not None:  # a TOML string, whatever it looks like ("1e3" stays text)
        overrides = [*(overrides or []), f"label={json.dumps(label)}"]
    scenario = load_scenario(ref, overrides, faults)
    check_laws(scenario)
    if zenoh_config is not None:
        check_run_zenoh_config(zenoh_config, scenario.bus.lease_s)
    if listen is not None:
        check_listen(listen)
    if show_progress:  # --quiet: nothing but the result (the warnings are in summary.json all the same)
        for warning in scenario_warnings(scenario):
            print(f"sff: warning: {warning}", file=sys.stderr)
        for line in design_lines(formation_design(scenario)):
            print(f"sff: {line}", file=sys.stderr)
    run_dir = prepare_run_dir(scenario, out)
    if not bare:
        compile_numeric_core(scenario)
    result = Launcher(scenario, run_dir, listen=listen, bare=bare, show_progress=show_progress,
                      zenoh_config=zenoh_config, started_at=started_at, early_plant=early_plant).run()
    if figures and not bare:
        why_not = draw_figures(result)
        if why_not:
            result.message += f"\n{why_not}"
    return result


def draw_figures(result: RunResult, progress: bool = False) -> str | None:
    """Draw a finished run's figures (``progress``: a bar on a terminal); None when they were
    drawn or there is nothing to draw, else the line that says why not - a figure never hides the
    run's own outcome. A KeyboardInterrupt goes through (the figures drawn so far are whole)."""
    run_dir = result.run_dir
    if result.exit_code == EXIT_INTERRUPTED:  # stop promptly when asked to; the figures can wait
        return f"figures not drawn: sff plot {run_dir} draws them"
    if not (run_dir / "results.h5").exists():
        return None
    from sff.scenarios.report.figures import make_figures

    try:
        make_figures(run_dir, progress=progress)
    except Exception as error:
        return f"(figures not drawn: {error})"
    return None
