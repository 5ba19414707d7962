"""Several machines, for real: the plant and each agent in a Linux network namespace of its own,
joined by veth links to a bridge in a namespace of its own, addresses on those links only.

Needs root (CAP_NET_ADMIN) and `ip netns`; skips with the reason where either is missing. Every
namespace (and so every veth end) is removed afterwards, also when a test fails, and every
process a test starts is killed by its process group.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from sff.plant.results import digest_of
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, pid_alive

PROBE = Path(__file__).with_name("probe.py")
SUBNET = "10.77.{}.{}"
PORT = 7447
AGENT_PORT = 7450


def _netns_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "the `ip` command is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"sff-probe-{os.getpid()}"
    result = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if result.returncode != 0:
        return f"`ip netns add` is not permitted here: {result.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


REASON = _netns_unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


def ip(*args: str, ns: str | None = None) -> None:
    command = ["ip", *(["-n", ns] if ns else []), *args]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}: {result.stderr.strip()}")


class Lab:
    """Namespaces host0 (the plant), host1..hostN (agents), all on one bridge."""

    def __init__(self, hosts: int) -> None:
        tag = uuid.uuid4().hex[:6]
        self.subnet = 77
        self.bridge_ns = f"sff-{tag}-br"
        self.hosts = [f"sff-{tag}-h{h}" for h in range(hosts)]
        self.veth = {}
        self.processes: list[subprocess.Popen] = []
        ip("netns", "add", self.bridge_ns)
        ip("link", "add", "br0", "type", "bridge", ns=self.bridge_ns)
        ip("link", "set", "br0", "up", ns=self.bridge_ns)
        for h, ns in enumerate(self.hosts):
            ip("netns", "add", ns)
            ip("link", "set", "lo", "up", ns=ns)
            outer, inner = f"v{tag}{h}b", f"v{tag}{h}h"
            ip("link", "add", outer, "type", "veth", "peer", "name", inner)
            ip("link", "set", outer, "netns", self.bridge_ns)
            ip("link", "set", inner, "netns", ns)
            ip("link", "set", outer, "master", "br0", ns=self.bridge_ns)
            ip("link", "set", outer, "up", ns=self.bridge_ns)
            ip("addr", "add", f"{self.address(h)}/24", "dev", inner, ns=ns)
            ip("link", "set", inner, "up", ns=ns)
            self.veth[h] = outer

    def address(self, host: int) -> str:
        return SUBNET.format(self.subnet, host + 1)

    def start(self, host: int, *args: str, log: Path) -> subprocess.Popen:
        process = subprocess.Popen(["ip", "netns", "exec", self.hosts[host], *SFF, *args], stdout=subprocess.PIPE,
                                   stderr=open(log, "w"), text=True, start_new_session=True)
        self.processes.append(process)
        return process

    def probe(self, host: int, *args: str) -> dict:
        """Run tests/multihost/probe.py (a foreign session) in host's namespace; its JSON line."""
        process = subprocess.Popen(["ip", "netns", "exec", self.hosts[host], sys.executable, str(PROBE), *args],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.processes.append(process)
        out, err = process.communicate(timeout=30)
        assert process.returncode == 0, err[-2000:]
        return json.loads(out.strip().splitlines()[-1])

    def link(self, host: int, up: bool) -> None:
        ip("link", "set", self.veth[host], "up" if up else "down", ns=self.bridge_ns)

    def close(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                try:
                    os.killpg(process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            process.wait(timeout=10)
        for ns in [*self.hosts, self.bridge_ns]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def lab():
    lab = Lab(5)  # the plant, three agents, and a router (or an intruder)
    try:
        yield lab
    finally:
        lab.close()
        leftover = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(ns in leftover for ns in [*lab.hosts, lab.bridge_ns])
        assert not any(pid_alive(p.pid) for p in lab.processes)


def plant_args(lab: Lab, run_id: str, out: Path, *sets: str) -> list[str]:
    return ["plant", "paper", "--run-id", run_id, "--listen", f"tcp/{lab.address(0)}:{PORT}", "--out", str(out),
            *[arg for s in sets for arg in ("--set", s)]]


def agent_args(lab: Lab, fid: int, run_id: str) -> list[str]:
    """Follower fid on host fid: connects to the plant and to the earlier followers (complete graph)."""
    args = ["agent", "--id", str(fid), "--run-id", run_id, "--connect", f"tcp/{lab.address(0)}:{PORT}",
            "--listen", f"tcp/{lab.address(fid)}:{AGENT_PORT}"]
    for j in range(1, fid):
        args += ["--connect", f"tcp/{lab.address(j)}:{AGENT_PORT}"]
    return args


def wait_exit(process: subprocess.Popen, timeout_s: float) -> int:
    try:
        return process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{process.args[3:6]} did not exit within {timeout_s} s")


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def reference_digest():
    return digest_of(simulate(load_scenario("paper", ["sim.duration_s=5"])))


@pytest.mark.parametrize("agents_first", [False, True], ids=["plant-first", "agents-first"])
def test_the_paper_example_across_namespaces_has_the_single_host_digest(lab, tmp_path, reference_digest, agents_first):
    out = tmp_path / "plant"
    run_id = f"netns-{agents_first}"
    agents = []
    if not agents_first:
        plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=5"), log=tmp_path / "plant.log")
        time.sleep(1.0)
    for fid in (1, 2, 3):
        agents.append(lab.start(fid, *agent_args(lab, fid, run_id), log=tmp_path / f"agent-{fid}.log"))
    if agents_first:
        time.sleep(2.0)  # the agents wait for a plant that is not there yet
        plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=5"), log=tmp_path / "plant.log")
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        assert wait_exit(agent, 30) == 0
    result = summary(out)
    assert result["status"] == "completed" and result["steps"] == 500
    assert result["digest"] == reference_digest


def test_the_readmes_shortest_commands_the_plants_address_alone(lab, tmp_path, reference_digest):
    """Issue 17: an agent given only the plant's endpoint (the natural multi-host command, default
    mode) waited 60 s and failed ("no subscriber for ['sliding:1']"). These are the README's
    commands of "Several machines", word for word but for the host address."""
    out = tmp_path / "plant"
    plant = lab.start(0, "plant", "paper", "--run-id", "demo", "--listen", f"tcp/0.0.0.0:{PORT}", "--out", str(out),
                      "--set", "sim.duration_s=5", log=tmp_path / "plant.log")
    agents = [lab.start(fid, "agent", "--id", str(fid), "--run-id", "demo", "--connect", f"tcp/{lab.address(0)}:{PORT}",
                        log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    assert [wait_exit(agent, 30) for agent in agents] == [0, 0, 0]
    result = summary(out)
    assert result["status"] == "completed" and result["digest"] == reference_digest
    assert result["plant_messages_rejected"] == 0


def link_down_for_3_s(lab, tmp_path, run_id: str, *sets: str) -> tuple[int, dict]:
    """A run across the namespaces during which follower 2's host loses the network for 3 s."""
    out = tmp_path / "plant"
    plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=10", "sim.real_time_factor=2",
                                     "degraded.plant_grace_s=20", *sets), log=tmp_path / "plant.log")
    agents = [lab.start(fid, *agent_args(lab, fid, run_id), log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    deadline = time.monotonic() + 60
    while not (out / "results.h5").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    lab.link(2, up=False)  # follower 2's host loses the network: nothing is reset, packets are dropped
    time.sleep(3.0)
    lab.link(2, up=True)
    code = wait_exit(plant, 120)
    for agent in agents:
        wait_exit(agent, 30)
    return code, summary(out)


def test_a_link_down_for_3_s_is_waited_out_with_the_clean_result(lab, tmp_path):
    """Issue 16: the 0.5 s lease dropped follower 2 and the run ended "completed", exit 0, with
    another result. Now the links outlive the outage (bus.lease_s 10 s), the plant waits for the
    silent follower (degraded.freeze_limit_s 10 s), TCP delivers what was sent meanwhile."""
    code, result = link_down_for_3_s(lab, tmp_path, "netns-link-wait")
    assert code == 0 and result["status"] == "completed", result.get("error")
    assert result["digest"] == digest_of(simulate(load_scenario("paper", ["sim.duration_s=10"])))
    assert not [e for e in result["events"] if e["event"] == "gone"] and result["absence"] == {}
    waits = [e for e in result["events"] if e["event"] == "slow_step"]
    assert waits and max(e["waited_s"] for e in waits) > 2.0 and 2 in waits[0]["waited_for"]  # the pause, recorded


def test_a_link_down_for_3_s_beyond_a_short_freeze_limit_is_detected_degraded_and_rejoined(lab, tmp_path):
    code, result = link_down_for_3_s(lab, tmp_path, "netns-link-short", "degraded.freeze_limit_s=1")
    assert code == 1 and result["status"] == "degraded", result.get("error")
    assert "follower 2:" in result["error"] and "silent" in result["error"]
    events = [(e["event"], e.get("follower")) for e in result["events"]]
    assert ("gone", 2) in events and ("back", 2) in events, events  # detected, degraded, rejoined, recorded
    gone = next(e for e in result["events"] if e["event"] == "gone")
    back = next(e for e in result["events"] if e["event"] == "back")
    assert gone["cause"] == "silent" and 1.0 <= back["wall_time"] - gone["wall_time"] <= 8.0
    for fid in (1, 3):  # the others never left
        assert ("gone", fid) not in events
    assert set(result["absence"]) == {"2"} and result["absence"]["2"]["substituted_steps"]["silent"] > 0


def test_wrong_run_id_unknown_follower_and_a_second_copy_of_a_live_follower_exit_2(lab, tmp_path, reference_digest):
    out = tmp_path / "plant"
    run_id = "netns-ids"
    plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=5", "sim.real_time_factor=1"),
                      log=tmp_path / "plant.log")
    agents = [lab.start(fid, *agent_args(lab, fid, run_id), log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    deadline = time.monotonic() + 60
    while not (out / "results.h5").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    connect = ["--connect", f"tcp/{lab.address(0)}:{PORT}"]
    cases = [
        (["agent", "--id", "2", "--run-id", run_id, *connect, "--listen", f"tcp/{lab.address(2)}:{AGENT_PORT + 1}"],
         [f"follower 2 is already live in run {run_id}"]),
        (["agent", "--id", "9", "--run-id", run_id, *connect], ["follower 9", run_id, "not in the scenario"]),
        (["agent", "--id", "1", "--run-id", "no-such-run", *connect, "--startup-timeout-s", "3"],
         ["follower 1", "no-such-run", "no plant answered"]),
    ]
    for n, (args, says) in enumerate(cases):
        log = tmp_path / f"intruder-{n}.log"
        intruder = lab.start(2, *args, log=log)
        assert wait_exit(intruder, 30) == 2, log.read_text()
        text = log.read_text()
        assert all(part in text for part in says) and "Traceback" not in text, text
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        assert wait_exit(agent, 30) == 0
    result = summary(out)
    assert result["status"] == "completed" and result["digest"] == reference_digest  # the run was not disturbed
    assert not [e for e in result["events"] if e["event"] in ("gone", "back")]


ROUTER_HOST = 4


def test_the_paper_example_through_a_router_in_its_own_namespace(lab, tmp_path, reference_digest):
    """A star through `sff router`: the plant (a peer) and the agents (clients) connect to the
    router only; the router routes every message between them."""
    router_at = f"tcp/{lab.address(ROUTER_HOST)}:{PORT}"
    router = lab.start(ROUTER_HOST, "router", "--listen", router_at, log=tmp_path / "router.log")
    out = tmp_path / "plant"
    plant = lab.start(0, "plant", "paper", "--run-id", "netns-router", "--listen", f"tcp/{lab.address(0)}:{PORT}",
                      "--connect", router_at, "--out", str(out), "--set", "sim.duration_s=5", log=tmp_path / "plant.log")
    agents = [lab.start(fid, "agent", "--id", str(fid), "--run-id", "netns-router", "--mode", "client",
                        "--connect", router_at, log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        assert wait_exit(agent, 30) == 0
    assert router.poll() is None  # the router outlives the run
    result = summary(out)
    assert result["status"] == "completed" and result["digest"] == reference_digest


def _variant(source: Path, target: Path, change) -> Path:
    """A copy of a Zenoh config (JSON after sff certs' comment lines) changed by change(config)."""
    config = json.loads("".join(line for line in source.read_text().splitlines(True) if not line.startswith("//")))
    change(config)
    target.write_text(json.dumps(config))
    return target


def test_a_secured_run_across_namespaces_keeps_its_digest_and_refuses_outsiders(lab, tmp_path):
    """`sff certs` configs alone (no endpoint flags) form the run: mutual TLS, passwords, access
    control at the plant. Outsiders cannot join; an insider cannot publish another's keys."""
    certs = tmp_path / "certs"
    plant_at = f"tls/{lab.address(0)}:{PORT}"
    made = subprocess.run([*SFF, "certs", str(certs), "--plant-endpoint", plant_at], capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    run_id, out, duration = "netns-secure", tmp_path / "plant", 20
    plant = lab.start(0, "plant", "paper", "--run-id", run_id, "--zenoh-config", str(certs / "plant.json5"),
                      "--out", str(out), "--set", f"sim.duration_s={duration}", "--set", "sim.real_time_factor=1",
                      log=tmp_path / "plant.log")
    agents = [lab.start(fid, "agent", "--id", str(fid), "--run-id", run_id, "--zenoh-config",
                        str(certs / f"agent-{fid}.json5"), log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    deadline = time.monotonic() + 60
    while not (out / "results.h5").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert plant.poll() is None, (tmp_path / "plant.log").read_text()[-2000:]

    intruder, key = ROUTER_HOST, f"sff/{run_id}"
    insider = certs / "agent-3.json5"
    listen = ["--listen-key", f"{key}/state/3", "--listen-key", f"{key}/sliding/1"]
    # The yardstick: follower 3's own credentials read the run.
    seen = lab.probe(intruder, "--connect", plant_at, "--config", str(insider), *listen)
    assert seen["opened"] and seen["received"][f"{key}/state/3"] > 0, seen
    # Refused by Zenoh's TLS (no client certificate), its authentication (a wrong password), and a
    # plain TCP session on the TLS port: none can open a session, so none can read or write.
    no_cert = _variant(insider, tmp_path / "no-cert.json5", lambda c: [
        c["transport"]["link"]["tls"].pop(k) for k in ("connect_private_key", "connect_certificate")])
    wrong_password = _variant(insider, tmp_path / "wrong-password.json5",
                              lambda c: c["transport"]["auth"]["usrpwd"].update(password="guess"))
    refusals = {"no client certificate": ["--config", str(no_cert)],
                "wrong password": ["--config", str(wrong_password)],
                "plain tcp": ["--config", str(wrong_password), "--connect", f"tcp/{lab.address(0)}:{PORT}"]}
    for case, args in refusals.items():
        outcome = lab.probe(intruder, "--connect", plant_at, *args, *listen)
        assert outcome == {"opened": False, "error": outcome.get("error")}, (case, outcome)
    # Follower 1's credentials publishing on follower 2's keys, the plant's state and the stop:
    # dropped by the plant's access control (the plant never sees them: no rejection counted, the
    # run unchanged); on its own checkpoint key the same payload arrives and our validation rejects it.
    forger = certs / "agent-1.json5"
    forged = lab.probe(intruder, "--connect", plant_at, "--config", str(forger), "--put", f"{key}/control/2",
                       "--put", f"{key}/sliding/2", "--put", f"{key}/state/1", "--put", f"{key}/stop")
    assert forged["opened"] and forged["put"] > 100, forged
    own = lab.probe(intruder, "--connect", plant_at, "--config", str(forger), "--put", f"{key}/checkpoint/1",
                    "--listen-s", "0.3")
    assert own["opened"] and own["put"] > 10, own
    # Queries reach only the queryables that expect them: follower 1 gets its own checkpoint back,
    # not follower 2's (Zenoh's access control; the plant answers both when asked unchecked).
    asked = lab.probe(intruder, "--connect", plant_at, "--config", str(forger), "--listen-s", "0.1",
                      "--get", f"{key}/checkpoint/1", "--get", f"{key}/checkpoint/2")
    assert asked["replies"] == {f"{key}/checkpoint/1": 1, f"{key}/checkpoint/2": 0}, asked
    # The observer's config (sff watch) reads the run; what it publishes goes nowhere.
    observer = lab.probe(intruder, "--connect", plant_at, "--config", str(certs / "observer.json5"), *listen,
                         "--put", f"{key}/control/3")
    assert observer["opened"] and observer["received"][f"{key}/state/3"] > 0, observer

    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        assert wait_exit(agent, 30) == 0
    result = summary(out)
    assert result["status"] == "completed"
    assert result["digest"] == digest_of(simulate(load_scenario("paper", [f"sim.duration_s={duration}"])))
    rejected = result["rejected_by_kind"]
    assert rejected.get("checkpoint", 0) > 0, rejected  # what the access control lets through arrives
    assert set(rejected) == {"checkpoint"}, rejected  # nothing on the keys it refused
    assert not [e for e in result["events"] if e["event"] in ("gone", "back")]


def test_a_sweep_on_a_dask_cluster_across_namespaces_gives_every_points_digest(tmp_path):
    """Issue 19: the scheduler and the client on host0, a worker on each of host1 and host2 (two
    machines); every point runs on a worker and comes back to the client's --out. The cluster is
    the secured one of `sff cluster` (issue 25): mutual TLS across the veth links."""
    lab = Lab(3)
    try:
        address = f"tls://{lab.address(0)}:8786"
        certs = tmp_path / "certs"
        assert subprocess.run([*SFF, "certs", str(certs)], capture_output=True).returncode == 0

        def start(host: int, *argv: str) -> subprocess.Popen:
            process = subprocess.Popen(["ip", "netns", "exec", lab.hosts[host], sys.executable, "-m", *argv],
                                       stdout=subprocess.DEVNULL, stderr=open(tmp_path / f"h{host}.log", "a"),
                                       start_new_session=True)
            lab.processes.append(process)
            return process

        start(0, "sff.scenarios.cli", "cluster", "scheduler", "--certs", str(certs), "--host", lab.address(0),
              "--port", "8786")
        for h in (1, 2):
            start(h, "sff.scenarios.cli", "cluster", "worker", address, "--certs", str(certs), "--host", lab.address(h),
                  "--name", f"host{h}", "--local-directory", str(tmp_path / f"w{h}"))
        ready = subprocess.run(["ip", "netns", "exec", lab.hosts[0], sys.executable, "-c",
                                "import sys; from pathlib import Path; from distributed import Client; "
                                "from sff.scenarios.ops.dask_tls import DaskTLS; "
                                "Client(sys.argv[1], security=DaskTLS.of(Path(sys.argv[2]), 'client').security(), "
                                "timeout=60).wait_for_workers(2, timeout=60)", address, str(certs)],
                               capture_output=True, text=True, timeout=120)
        assert ready.returncode == 0, ready.stderr[-2000:]
        out = tmp_path / "sweep"
        sweep = subprocess.Popen(["ip", "netns", "exec", lab.hosts[0], *SFF, "sweep", "paper", "--out", str(out),
                                  "--scheduler", address, "--certs", str(certs), "--quiet", "--no-figures",
                                  "--set", "sim.duration_s=0.5",
                                  "--grid", "follower.1.mass_kg=1.0,1.2", "--grid", "controller.kappa1=2,10"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        lab.processes.append(sweep)
        _, err = sweep.communicate(timeout=240)
        assert sweep.returncode == 0, err[-2000:]
        rows = list(__import__("csv").DictReader((out / "sweep.csv").open()))
        assert len(rows) == 4 and all(r["status"] == "completed" for r in rows)
        for r in rows:
            point = ["sim.duration_s=0.5", f"follower.1.mass_kg={r['follower.1.mass_kg']}",
                     f"controller.kappa1={r['controller.kappa1']}"]
            assert summary(Path(r["run_dir"]))["digest"] == digest_of(simulate(load_scenario("paper", point)))
        assert {r["worker"] for r in rows} == {"host1", "host2"}  # both machines ran points
    finally:
        lab.close()
        leftover = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(ns in leftover for ns in [*lab.hosts, lab.bridge_ns])


def test_a_1000_follower_ring_on_ten_agent_hosts_completes_with_the_single_host_digest(tmp_path):
    """Issue 19: the plant on host0 and ten agent processes of 100 followers, one on each of
    host1..host10 (eleven machines); each agent process connects to the plant and to the host of
    its ring neighbour before it. Every follower takes part in every step (none substituted), the
    States and Controls go as one Batch per process and step, and the result is the in-process one."""
    sets = ["formation.followers=1000", "sim.duration_s=0.2", "sim.startup_timeout_s=300"]
    lab = Lab(11)
    try:
        out = tmp_path / "plant"
        plant = lab.start(0, "plant", "ring100", "--run-id", "thousand", "--listen", f"tcp/{lab.address(0)}:{PORT}",
                          "--out", str(out), *[arg for s in sets for arg in ("--set", s)], log=tmp_path / "plant.log")
        agents = []
        for h in range(1, 11):
            ids = [arg for fid in range(100 * (h - 1) + 1, 100 * h + 1) for arg in ("--id", str(fid))]
            before = 10 if h == 1 else h - 1  # the host of the ring neighbour before this one's first follower
            connect = [] if h == 1 else ["--connect", f"tcp/{lab.address(before)}:{AGENT_PORT}"]
            connect += ["--connect", f"tcp/{lab.address(1)}:{AGENT_PORT}"] if h == 10 else []
            agents.append(lab.start(h, "agent", *ids, "--run-id", "thousand", "--connect",
                                    f"tcp/{lab.address(0)}:{PORT}", "--listen", f"tcp/{lab.address(h)}:{AGENT_PORT}",
                                    *connect, log=tmp_path / f"agent-{h}.log"))
        assert wait_exit(plant, 240) == 0, (tmp_path / "plant.log").read_text()[-3000:]
        assert [wait_exit(agent, 60) for agent in agents] == [0] * 10
        result = summary(out)
        assert result["status"] == "completed" and result["steps"] == 20 and result["n_followers"] == 1000
        assert result["fan_out"]["processes_batched"] == 10 and result["fan_out"]["followers_batched"] == 1000
        assert result["fan_out"]["states_one_by_one"] == 0
        assert result["plant_messages_rejected"] == 0 and all(f["messages_rejected"] == 0 for f in result["followers"])
        assert not result["absence"], result["absence"]  # every follower live in every step
        assert result["digest"] == digest_of(simulate(load_scenario("ring100", sets)))
    finally:
        lab.close()
        leftover = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(ns in leftover for ns in [*lab.hosts, lab.bridge_ns])
