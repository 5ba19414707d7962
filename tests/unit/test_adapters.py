"""The two process adapters driven through a fake session (no Zenoh): what each declares is the
protocol table's (bus/protocol.py), and a sample of every row it takes in reaches its handler and
changes what it should - through the same subscriber callbacks, inbox and dispatch as a run."""

from __future__ import annotations

import json
import signal
import tomllib
from types import SimpleNamespace

import pytest
import zenoh

from sff.agents.config import parse_scenario
from sff.agents.core import AgentCore
from sff.agents.process import AgentHost
from sff.bus.messages import SCENARIO_JSON, Batch, Checkpoint, Control, Ping, Pong, Sliding, State, Stop, protocol_attachment
from sff.bus.process import deliver_signals_to
from sff.bus.protocol import ROWS, Role, Transport, dispatch_table, key_of, queryables, received_by, subscribed_by, wildcard
from sff.bus.wiring import token_key
from sff.plant.process import PlantProcess
from sff.scenarios.spec.loader import dump_scenario, load_scenario
from sff.scenarios.spec.model import plant_settings, resolved_data

RUN = "unit"


class Stamp:
    def __init__(self, zid: str, ns: int = 1) -> None:
        self.zid, self.ns = zid, ns

    def get_id(self) -> str:
        return self.zid

    def get_time_as_ntp64(self):
        return SimpleNamespace(as_nanos=lambda: self.ns)


class Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def __len__(self) -> int:
        return len(self.data)

    def to_bytes(self) -> bytes:
        return self.data

    def to_string(self) -> str:
        return self.data.decode()


def sample(key: str, payload: bytes, zid: str | None) -> SimpleNamespace:
    return SimpleNamespace(key_expr=key, payload=Payload(payload), timestamp=Stamp(zid) if zid else None,
                           attachment=None, kind=None)


class Publisher:
    def __init__(self) -> None:
        self.puts: list[bytes] = []
        self.matching_status = SimpleNamespace(matching=True)

    def put(self, payload, timestamp=None, attachment=None) -> None:
        self.puts.append(payload)

    def undeclare(self) -> None:
        pass


class Query:
    """A query as a queryable sees it: its answers are kept."""

    def __init__(self, key: str, payload: bytes = b"", attachment: bytes | None = None) -> None:
        self.key_expr, self.replies, self.errors = key, [], []
        self.payload = Payload(payload) if payload else None
        self.attachment = Payload(attachment) if attachment is not None else None

    def reply(self, key, payload, attachment=None) -> None:
        self.replies.append(payload)

    def reply_err(self, payload) -> None:
        self.errors.append(payload)


class Session:
    """What an adapter asks of a zenoh.Session, recorded."""

    def __init__(self, zid: str) -> None:
        self.zid = zid
        self.subscribers, self.queryables, self.publishers, self.token_subscribers = {}, {}, {}, {}
        self.tokens: list[str] = []
        self.queries: list[str] = []
        self.info = SimpleNamespace(zid=lambda: zid, routers_zid=lambda: [], peers_zid=lambda: [])

    def declare_subscriber(self, key, callback):
        self.subscribers[key] = callback
        return key

    def declare_queryable(self, key, callback):
        self.queryables[key] = callback
        return key

    def declare_publisher(self, key, **options):
        return self.publishers.setdefault(key, Publisher())

    def liveliness(self):
        return SimpleNamespace(declare_subscriber=lambda key, callback, history=False:
                               self.token_subscribers.setdefault(key, callback),
                               declare_token=lambda key: self.tokens.append(key))

    def new_timestamp(self) -> Stamp:
        return Stamp(self.zid)

    def get(self, key, handler=None, **options):
        self.queries.append(key)
        return []

    def deliver(self, key: str, payload: bytes, zid: str | None) -> None:
        """A sample on ``key``, through the subscriber declared for it (exactly, or its wildcard)."""
        for pattern, callback in self.subscribers.items():
            if pattern == key or (pattern.endswith("/*") and key.rsplit("/", 1)[0] == pattern[:-2]):
                callback(sample(key, payload, zid))
                return
        raise AssertionError(f"nobody subscribes to {key}")


def drain(adapter) -> None:
    """Hand every queued event to the adapter, as its dispatcher would."""
    while (event := adapter.inbox.get(0.0)) is not None:
        adapter._handle(event)


@pytest.fixture
def signals():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    deliver_signals_to(None)  # the adapters' inboxes took the signals (Inbox.take_signals)
    for s, handler in saved.items():
        signal.signal(s, handler)


@pytest.fixture
def plant(tmp_path, signals):
    """The paper's plant (bare: no physics) with its receivers declared on a fake session, every follower live from its
    own session, step 0's states out."""
    scenario = load_scenario("paper", [])
    process = PlantProcess(plant_settings(scenario), dump_scenario(scenario), tmp_path, RUN, listen=[], bare=True)
    session = Session("plant")
    process._declare(session)
    process.load_numeric_core()  # in a run: once the session listens, while the agents start
    for fid in process.ids:
        assert process.lockstep.on_pong(fid, f"agent{fid}", -1) is None
    process.lockstep.start()
    process.wall_start = 0.0
    process.lockstep.tick()
    return process, session


def test_the_plant_declares_what_the_table_says_and_has_a_handler_for_every_kind_it_takes():
    with pytest.raises(AttributeError):  # a row without its handler is refused when the adapter is made
        dispatch_table(object(), Role.PLANT)
    kinds = {r.name for r in subscribed_by(Role.PLANT)}
    assert kinds == {"control", "controls", "checkpoint"}
    assert set(queryables(Role.PLANT)) == {"checkpoint", "scenario", "live"}


def test_the_plants_receivers_are_the_table_and_every_kind_reaches_its_handler(plant):
    process, session = plant
    assert set(session.subscribers) == {wildcard(r, RUN) for r in subscribed_by(Role.PLANT)}
    assert set(session.queryables) == {f"sff/{RUN}/checkpoint/*", f"sff/{RUN}/scenario", f"sff/{RUN}/live"}
    assert set(session.token_subscribers) == {token_key(received_by(Role.PLANT, Transport.TOKEN), RUN)}
    states = session.publishers[f"sff/{RUN}/state/1"].puts
    assert State.decode(states[-1]).step == 0

    def control(fid: int, step: int, zid: str | None = None, key_id: int | None = None) -> bytes:
        payload = Control(fid, step, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, False, 1, 0).encode()
        session.deliver(f"sff/{RUN}/control/{key_id or fid}", payload, zid or f"agent{fid}")
        drain(process)
        return payload

    control(1, 0, key_id=2)  # the key names another sender: the one check refuses it
    control(2, 0, zid="stranger")  # from a session that does not speak for 2
    assert process.rejections.by_kind == {"control": 2}
    assert process.lockstep.missing == 3
    control(1, 0)
    control(2, 0)
    batch = Batch((3,), (Control(3, 0, (0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, 0.0, False, 1, 0).encode(),)).encode()
    session.deliver(f"sff/{RUN}/controls/abcdef", batch, "agent3")  # a Batch on another session's key
    drain(process)
    assert process.rejections.by_kind == {"control": 2, "batch": 1} and process.lockstep.missing == 1
    session.deliver(f"sff/{RUN}/controls/agent3".replace("agent3", "a3"), batch, "a3")  # session id a3: not 3's
    drain(process)
    assert process.lockstep.missing == 1
    control(3, 0)
    assert process.lockstep.steps_done == 1 and State.decode(states[-1]).step == 1  # step 0 done, step 1 out

    checkpoint = Checkpoint(2, 1, (0.5,) * 6).encode()  # W_i: 3 m floats
    session.deliver(f"sff/{RUN}/checkpoint/2", checkpoint, "agent1")  # not 2's session
    drain(process)
    assert 2 not in process.checkpoints
    session.deliver(f"sff/{RUN}/checkpoint/2", checkpoint, "agent2")
    drain(process)
    assert process.checkpoints[2][0] == 1

    session.token_subscribers[f"sff/{RUN}/alive/agent/*"](SimpleNamespace(key_expr=f"sff/{RUN}/alive/agent/02",
                                                                          kind=None))
    drain(process)
    assert process.rejections.by_kind["liveliness"] == 1

    live, restore = Query(f"sff/{RUN}/live"), Query(f"sff/{RUN}/checkpoint/2")
    session.queryables[f"sff/{RUN}/live"](live)
    session.queryables[f"sff/{RUN}/checkpoint/*"](restore)
    assert live.replies == [b"[1, 2, 3]"] and restore.replies == [checkpoint]
    refused = Query(f"sff/{RUN}/scenario", attachment=b"sff-protocol=1")
    session.queryables[f"sff/{RUN}/scenario"](refused)
    assert refused.replies == [] and b"speaks sff protocol" in refused.errors[0]
    # the scenario: TOML, or - asked with format=json, as sff agents ask - the same values as JSON
    plain, asked = (Query(f"sff/{RUN}/scenario", attachment=protocol_attachment(challenge=b"c" * 16, **extra))
                    for extra in ({}, {"format": SCENARIO_JSON}))
    session.queryables[f"sff/{RUN}/scenario"](plain)
    session.queryables[f"sff/{RUN}/scenario"](asked)
    assert plain.replies == [process.scenario_bytes] and tomllib.loads(plain.replies[0].decode())["name"] == "paper"
    assert json.loads(asked.replies[0]) == tomllib.loads(plain.replies[0].decode())
    assert parse_scenario(asked.replies[0].decode()) == parse_scenario(plain.replies[0].decode())


def test_the_scenario_as_json_carries_every_presets_values_exactly_and_bad_json_is_named():
    """sff agents ask for the scenario as JSON (a twentieth of the time to read at 1,000 followers):
    what they read must be what the TOML says, float for float, for every shipped preset and a
    1,000-follower ring; a reply that is neither is refused, naming what it is not."""
    import math

    from sff.agents.config import ConfigError
    from sff.bus.messages import scenario_as_json
    from sff.scenarios.spec.loader import preset_names

    cases = [load_scenario(name, []) for name in preset_names()]
    cases.append(load_scenario("ring100", ["formation.followers=1000", "network.default.delay={kind=\"constant\", "
                                           "value_s=0.1}"]))
    for scenario in cases:
        text = dump_scenario(scenario)
        data, encoded = tomllib.loads(text), scenario_as_json(tomllib.loads(text))
        assert parse_scenario(encoded.decode()) == data, scenario.name
        assert len(encoded) < len(text.encode())
    assert scenario_as_json({"x": math.inf})  # Python's JSON carries an infinite bound as the TOML does
    assert scenario_as_json({"when": __import__("datetime").date(2026, 1, 1)}) is None  # a TOML date: the reply stays TOML
    with pytest.raises(ConfigError, match="not a JSON scenario"):
        parse_scenario('{"name": "paper"')
    with pytest.raises(ConfigError, match="not a TOML scenario"):
        parse_scenario("name = ")


def test_every_row_has_a_receiver_and_every_receiver_role_has_its_handlers():
    made = {"plant": PlantProcess, "follower": AgentHost, "process": AgentHost}
    for role in (Role.PLANT, Role.FOLLOWER, Role.PROCESS):
        for r in subscribed_by(role):
            assert hasattr(made[role.value], f"on_{r.name}"), (role, r.name)
        for method in queryables(role).values():
            assert hasattr(made[role.value], method), (role, method)
    assert all(r.receivers for r in ROWS)


@pytest.fixture
def agent(signals):
    """Follower 1 of the paper's example in an agent process on a fake session, declared and live."""
    data = resolved_data(load_scenario("paper", []))
    from sff.agents.config import follower_config, run_settings

    host = AgentHost([1], RUN, connect=["tcp/127.0.0.1:1"])
    host.settings = settings = run_settings(data)
    host.cores[1] = AgentCore(follower_config(data, 1), settings)
    host.senders.learn("plant", "plant")
    host.on_declared = None
    session = Session("agent1")
    host._declare(session)
    return host, session


def test_the_agents_receivers_are_the_table_and_a_step_goes_through_them(agent):
    host, session = agent
    assert set(session.subscribers) == {f"sff/{RUN}/state/1", f"sff/{RUN}/sliding/*", f"sff/{RUN}/stop"}
    assert set(session.queryables) == {key_of(next(r for r in ROWS if r.name == "report"), RUN, 1)}
    assert set(session.token_subscribers) == {f"sff/{RUN}/alive/**"} and session.tokens == [f"sff/{RUN}/alive/agent/1"]
    for j in (2, 3):  # the neighbours' tokens: their subscriptions came before them
        session.token_subscribers[f"sff/{RUN}/alive/**"](SimpleNamespace(key_expr=f"sff/{RUN}/alive/agent/{j}",
                                                                        kind=zenoh.SampleKind.PUT))
    session.deliver(f"sff/{RUN}/state/1", State(0, 0.0, (10.0, 0.0, 0.0), (0.0, 0.0, 0.0)).encode(), "plant")
    drain(host)
    host.stepping.progress()
    (sliding,) = session.publishers[f"sff/{RUN}/sliding/1"].puts
    assert Sliding.decode(sliding).step == 0
    session.deliver(f"sff/{RUN}/sliding/2", Sliding(2, 0, 0.0, 0, (0.1, 0.0, 0.0)).encode(), "agent2")
    drain(host)
    host.stepping.progress()
    assert session.publishers[f"sff/{RUN}/control/1"].puts == []  # s_3 still missing
    session.deliver(f"sff/{RUN}/sliding/3", Sliding(3, 0, 0.0, 0, (0.1, 0.0, 0.0)).encode(), "agent3")
    drain(host)
    host.stepping.progress()
    (control,) = session.publishers[f"sff/{RUN}/control/1"].puts
    assert Control.decode(control).step == 0
    rejected = host.rejections.total
    session.deliver(f"sff/{RUN}/sliding/3", Sliding(3, 1, 0.01, 1, (0.1, 0.0, 0.0)).encode(), "stranger-of-3")
    drain(host)
    assert host.rejections.total == rejected + 1  # 3 speaks from its first session only

    ping = Query(f"sff/{RUN}/report/1", Ping(0).encode())
    session.queryables[f"sff/{RUN}/report/1"](ping)
    assert Pong.decode(ping.replies[0]) == Pong(1, 0, False)
    session.deliver(f"sff/{RUN}/stop", Stop(1, "completed").encode(), "stranger")  # not the plant's session
    drain(host)
    assert host.stepping.stopped is None and host.rejections.total >= 2
    session.deliver(f"sff/{RUN}/stop", Stop(1, "completed").encode(), "plant")
    drain(host)
    assert host.stepping.stopped is not None


def test_a_process_of_several_followers_takes_its_states_in_one_batch_on_its_own_key(signals):
    data = resolved_data(load_scenario("paper", []))
    from sff.agents.config import follower_config, run_settings

    host = AgentHost([1, 2], RUN, connect=["tcp/127.0.0.1:1"])
    host.settings = settings = run_settings(data)
    for fid in (1, 2):
        host.cores[fid] = AgentCore(follower_config(data, fid), settings)
    host.senders.learn("plant", "plant")
    host.on_declared = None
    session = Session("ab12")
    host._declare(session)
    assert host.role is Role.PROCESS
    assert {f"sff/{RUN}/states/ab12", f"sff/{RUN}/state/1", f"sff/{RUN}/state/2"} <= set(session.subscribers)
    states = [State(0, 0.0, (10.0, 0.0, 0.0), (0.0, 0.0, 0.0)).encode() for _ in (1, 2)]
    session.deliver(f"sff/{RUN}/states/ab12", Batch((1, 2), tuple(states)).encode(), "plant")
    drain(host)
    assert host.stepping.states.keys() == {1, 2}


def ring_of_6_host_of_1_2_3(*overrides: str):
    """An agent process hosting followers 1, 2, 3 of a ring of 6 (session aa01), declared on a fake session."""
    from sff.agents.config import follower_config, run_settings

    data = resolved_data(load_scenario("ring100", ["formation.followers=6", *overrides]))
    host = AgentHost([1, 2, 3], RUN, connect=["tcp/127.0.0.1:1"])
    host.settings = settings = run_settings(data)
    for fid in (1, 2, 3):
        host.cores[fid] = AgentCore(follower_config(data, fid), settings)
    host.senders.learn("plant", "plant")
    host.on_declared = None
    session = Session("aa01")
    host._declare(session)
    return host, session


def test_a_process_of_several_sends_its_s_i_in_one_batch_to_processes_that_take_batches(signals):
    """Followers 1, 2, 3 of a ring of 6 in one process (session aa01): 2's neighbours are all here, 1's
    other neighbour 6 is a foreign agent (session f6, one by one), 3's other neighbour 4 is in a
    process that takes Batches (aa04). Which s_i go in the Batch, which one by one, and what is refused."""
    host, session = ring_of_6_host_of_1_2_3()
    assert host.settings.batch_sliding
    assert f"sff/{RUN}/slidings/*" in session.subscribers
    batches = session.publishers[f"sff/{RUN}/slidings/aa01"].puts
    one_by_one = {fid: session.publishers[f"sff/{RUN}/sliding/{fid}"].puts for fid in (1, 2, 3)}
    for j in (1, 2, 3, 4, 6):
        session.token_subscribers[f"sff/{RUN}/alive/**"](SimpleNamespace(key_expr=f"sff/{RUN}/alive/agent/{j}",
                                                                        kind=zenoh.SampleKind.PUT))

    def step(k: int, present: bytes = b"") -> None:
        states = tuple(State(k, k * 0.01, (10.0, 0.0, 0.0), (0.0, 0.0, 0.0), present).encode() for _ in (1, 2, 3))
        session.deliver(f"sff/{RUN}/states/aa01", Batch((1, 2, 3), states).encode(), "plant")
        drain(host)
        host.stepping.progress()

    def sliding(j: int, k: int) -> bytes:
        return Sliding(j, k, k * 0.01, k, (0.1 * j, 0.0, 0.0)).encode()

    def neighbours(k: int, batch_of_4: bool = True) -> None:
        session.deliver(f"sff/{RUN}/sliding/6", sliding(6, k), "f6")
        if batch_of_4:  # 5's s_i is for 4's and 6's processes: skipped here, unread
            session.deliver(f"sff/{RUN}/slidings/aa04", Batch((4, 5), (sliding(4, k), b"\xc1")).encode(), "aa04")
        drain(host)
        host.stepping.progress()

    step(0)  # step 0: nobody is known to take Batches yet: every s_i that crosses goes one by one
    assert [len(one_by_one[fid]) for fid in (1, 2, 3)] == [1, 0, 1]  # 2's neighbours are all here
    assert Batch.decode(batches[-1]) == Batch((), ())  # the Batch goes all the same: p1 takes Batches
    neighbours(0)
    controls = session.publishers[f"sff/{RUN}/controls/aa01"].puts
    assert [Control.decode(m).step for m in Batch.decode(controls[-1]).messages] == [0, 0, 0]
    assert host.rejections.total == 0 and host.batching_sessions == {"aa04"}

    step(1)  # 4 speaks from aa04, which takes Batches: 3's s_i goes in ours; 6 (f6) does not: 1's one by one
    assert Batch.decode(batches[-1]).followers == (3,) and Sliding.decode(Batch.decode(batches[-1]).messages[0]).step == 1
    assert [len(one_by_one[fid]) for fid in (1, 2, 3)] == [2, 0, 1]
    neighbours(1)
    assert Batch.decode(controls[-1]).followers == (1, 2, 3)

    # Refused as on sliding/I, and counted: a Batch on another session's key, one that is not a Batch,
    # a Sliding of 4 from a session that does not speak for it, and a replay of an older step's.
    for key, payload, zid in ((f"sff/{RUN}/slidings/aa04", Batch((4,), (sliding(4, 2),)).encode(), "aa09"),
                              (f"sff/{RUN}/slidings/aa04", b"\x93\x0b", "aa04"),
                              (f"sff/{RUN}/slidings/aa09", Batch((4,), (sliding(4, 2),)).encode(), "aa09"),
                              (f"sff/{RUN}/slidings/aa04", Batch((4,), (sliding(4, 0),)).encode(), "aa04")):
        session.deliver(key, payload, zid)
        drain(host)
    assert host.rejections.by_kind == {"batch": 2, "sliding": 2}
    assert "aa09" in host.batching_sessions and host.senders.known[4] == "aa04"

    step(2, present=bytes([0b110111]))  # 4 is out of step 2: it may come back elsewhere, so 3's goes one by one
    assert Batch.decode(batches[-1]).followers == () and [len(one_by_one[fid]) for fid in (1, 2, 3)] == [3, 0, 2]


def test_with_batch_sliding_false_every_s_i_goes_one_by_one(signals):
    host, session = ring_of_6_host_of_1_2_3("bus.batch_sliding=false")
    assert f"sff/{RUN}/slidings/aa01" not in session.publishers
    host.put_slidings([(fid, Sliding(fid, 0, 0.0, 0, (0.0, 0.0, 0.0)).encode()) for fid in (1, 2, 3)])
    assert [len(session.publishers[f"sff/{RUN}/sliding/{fid}"].puts) for fid in (1, 2, 3)] == [1, 1, 1]


def test_a_follower_alone_holds_its_s_i_for_neighbours_that_take_batches_and_reads_theirs(signals):
    """Follower 1 of paper-delay (delays of 0.7 s or more: s_i held for ten steps) alone in a process
    (session a1). Until its neighbours' sessions have said they read held Slidings, each s_i goes one
    by one; then ten steps' go in one Batch on sliding/1, after u_1 of the last. A neighbour's Batch
    on sliding/J is read as its Slidings; one naming another follower is refused; the same again is
    ignored; a neighbour's token coming back has the last Batch put again, byte for byte."""
    from sff.agents.config import follower_config, run_settings
    from sff.bus.inbox import Event

    data = resolved_data(load_scenario("paper-delay", []))
    host = AgentHost([1], RUN, connect=["tcp/127.0.0.1:1"])
    host.settings = settings = run_settings(data)
    assert (settings.phases, settings.sliding_hold_steps) == (2, 10)
    host.cores[1] = AgentCore(follower_config(data, 1), settings)
    host.senders.learn("plant", "plant")
    host.on_declared = None
    session = Session("a1")
    host._declare(session)
    assert host.role is Role.FOLLOWER and {f"sff/{RUN}/held/2", f"sff/{RUN}/held/3"} <= set(session.subscribers)
    mine, words = session.publishers[f"sff/{RUN}/sliding/1"].puts, session.publishers[f"sff/{RUN}/held/1"].puts
    controls = session.publishers[f"sff/{RUN}/control/1"].puts
    alive = session.token_subscribers[f"sff/{RUN}/alive/**"]
    for j in (2, 3):
        alive(SimpleNamespace(key_expr=f"sff/{RUN}/alive/agent/{j}", kind=zenoh.SampleKind.PUT))
    drain(host)
    assert words == [b"a1"] * 2  # each neighbour's token came after its subscriptions: it hears this (our session id)

    def event(key: str, payload: bytes, source: str) -> None:
        host._handle(Event(key.rsplit("/", 2)[-2], f"sff/{RUN}/{key}", payload, Stamp(source), 1, source))
        host.stepping.progress()

    def step(k: int) -> None:
        event("state/1", State(k, k * 0.01, (10.0, 0.0, 0.0), (0.0, 0.0, 0.0)).encode(), "plant")

    def sliding(j: int, k: int) -> bytes:
        return Sliding(j, k, k * 0.01, k, (0.1 * j, 0.0, 0.0)).encode()

    step(0)
    assert [Sliding.decode(m).step for m in mine] == [0]
    for j in (2, 3):  # their s_j(0), one by one, and their word that they read held Slidings
        event(f"sliding/{j}", sliding(j, 0), f"a{j}")
        assert not host.holds(1)
        event(f"held/{j}", f"a{j}".encode(), f"a{j}")
    assert host.holding == {2: {"a2"}, 3: {"a3"}} and host.holds(1)
    for k in range(1, 10):
        step(k)
        assert len(controls) == k + 1  # u_1(k) waits for nothing: s_j(k - 1) is no step's but the next Batch's
        assert len(mine) == (1 if k < 9 else 2)
    assert [Sliding.decode(m).step for m in Batch.decode(mine[-1]).messages] == list(range(1, 10))
    assert Batch.decode(mine[-1]).followers == (1,) * 9

    step(10)  # the step after a Batch waits for the neighbours' Batches of steps 1-9
    assert len(controls) == 10
    theirs = {j: Batch((j,) * 9, tuple(sliding(j, k) for k in range(1, 10))).encode() for j in (2, 3)}
    event("sliding/2", theirs[2], "a2")
    assert len(controls) == 10
    event("sliding/3", theirs[3], "a3")
    assert len(controls) == 11 and host.rejections.total == 0
    assert all(host.cores[1].last_sequence[j] == 9 for j in (2, 3))

    event("sliding/2", theirs[2], "a2")  # the same Batch again: ignored
    assert host.rejections.total == 0
    event("sliding/2", Batch((3,), (sliding(3, 10),)).encode(), "a2")  # on 2's key, a Batch naming 3
    assert host.rejections.by_kind == {"batch": 1}

    before = len(mine)
    alive(SimpleNamespace(key_expr=f"sff/{RUN}/alive/agent/2", kind=zenoh.SampleKind.PUT))
    drain(host)
    assert len(mine) == before + 1 and mine[-1] == mine[-2]  # 2's link came back: the last Batch again
    assert len(words) == 3  # ... and our word (2 may be a new process)
    event("sliding/2", theirs[2], "a9")  # 2's Batch again, from a stranger's session
    event("held/2", b"a2", "a9")  # 2's word replayed under another session's id: it names its own
    event("held/5", b"a5", "a5")  # for a follower that is no neighbour here
    assert host.rejections.by_kind == {"batch": 1, "sliding": 1, "held": 2} and host.holding[2] == {"a2"}
    event("held/2", b"a9", "a9")  # a session that does not speak for 2 says it: kept, and changes nothing
    assert host.holding[2] == {"a2", "a9"} and host.holds(1)
    # 2's Batches replayed under a third session's id - its last, and an older one: refused, and they
    # change nothing of who reads held Slidings
    rejected = host.rejections.total
    event("sliding/2", theirs[2], "a3")
    event("sliding/2", Batch((2, 2), (sliding(2, 3), sliding(2, 4))).encode(), "a3")
    assert host.rejections.total == rejected + 3 and host.holding == {2: {"a2", "a9"}, 3: {"a3"}}
    host.senders.known[3] = "a7"  # 3 speaks from another session now (restarted): not held for until it says so
    assert not host.holds(1)
    event("held/3", b"a7", "a7")
    assert host.holds(1)
