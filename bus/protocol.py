"""The protocol in one table: a row per kind of message a run carries.

Each row says what travels (its message classes), on which key (the ``Keys`` method that makes it
and the pattern docs/PROTOCOL.md shows, under ``sff/<run>/``), who sends it and who takes it in
(``Role``), its size limit, how it travels (a put, a query and its answers, a liveliness token),
for a query how it is asked and whose answer counts, whether it is a Batch (several followers'
messages in one put) and whether a keyed run signs it (``bus.auth``).

What reads the table: the ACL that ``sff certs`` writes (``scenarios.ops.certs``: what each role
may put, answer, ask and declare a token on), ``sff watch`` (its keys), a test that holds
docs/PROTOCOL.md's table to it, and the process adapters, which declare their subscribers and
queryables from the rows (``subscribed_by``, ``answered_by``) and hand each kind to ``on_<name>``
(``handler``). A new kind is one row and one handler.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from sff.bus.keys import SESSION_ID_MAX_BYTES, Keys
from sff.bus.messages import (
    BATCH_MAX_BYTES,
    CHECKPOINT_MAX_BYTES,
    LIVE_MAX_BYTES,
    MAX_PAYLOAD_BYTES,
    MAX_REPORT_BYTES,
    Batch,
    Checkpoint,
    Control,
    LinkReport,
    Ping,
    Pong,
    Progress,
    ReportRequest,
    Sliding,
    State,
    Stop,
)
from sff.bus.session import AGENT_MAX_MESSAGE_BYTES

# How long each query waits for its answers (the querier's side).
SCENARIO_QUERY_TIMEOUT_S = 1.0  # an agent asks again until its start-up timeout: the plant may start after it
LIVE_QUERY_TIMEOUT_S = 0.5  # an agent asks whether the plant is still there; the plant answers at once
PING_TIMEOUT_S = 1.0  # how long a Ping waits for its Pong (a new Ping goes out every ping period meanwhile)
REPORT_TIMEOUT_S = 5.0  # a ReportRequest, and the request for the whole link report at the end
FAULT_TIMEOUT_S = 10.0  # the launcher carries the fault out (starts or kills a process) before it answers


class Role(enum.Enum):
    """Who takes part in a run. A FOLLOWER is an agent process of one follower, a PROCESS one of
    several (it may take its States, send its Controls and exchange its followers' sliding
    variables in Batches)."""

    PLANT = "plant"
    FOLLOWER = "follower"
    PROCESS = "process"
    LAUNCHER = "launcher"  # sff run: carries out the scheduled faults
    OBSERVER = "observer"  # sff watch: holds no key, publishes nothing


class Transport(enum.Enum):
    PUT = "put"  # a sample put on the key; the receivers subscribe
    QUERY = "query"  # the senders query, the receivers declare the queryable and answer
    TOKEN = "token"  # a liveliness token; the receivers watch it


@dataclass(frozen=True)
class Query:
    """How a query is asked and whose answer the querier takes."""

    timeout_s: float
    answer_counts: str  # whose answer the querier takes (any other is ignored)
    target: str = "all"  # every queryable on the key is asked (zenoh.QueryTarget.ALL)
    consolidation: str = "none"  # every answer is handed over, not Zenoh's pick (zenoh.ConsolidationMode.NONE)


@dataclass(frozen=True)
class Row:
    name: str  # the kind; its handler is on_<name>
    messages: tuple[type, ...]  # for a query: what is asked, then what answers
    key: str  # the Keys method (or property) that makes the key
    pattern: str  # the key under sff/<run>/: <I> a follower id, <Z> a Zenoh session id, <n> a fault's name
    senders: frozenset[Role]  # who puts, queries or declares the token
    receivers: frozenset[Role]  # who subscribes, answers or watches
    max_bytes: int | None  # the largest payload taken in (a query's: of its answer); None for a token
    transport: Transport
    query: Query | None = None
    batch_of: str | None = None  # a Batch: the kind whose messages of one step it carries for several followers
    signed: bool = True  # in a keyed run it carries the run key's MAC (bus.auth)
    public: bool = False  # a keyless observer may read it (or ask it) all the same

    @property
    def batched(self) -> bool:
        return self.batch_of is not None

    @property
    def variable(self) -> str | None:
        """What the key's last part names: "follower", "session", "fault", or None (one key per run)."""
        return {"<I>": "follower", "<Z>": "session", "<n>": "fault"}.get(self.pattern.rsplit("/", 1)[-1])


_P, _F, _K, _L, _O = Role.PLANT, Role.FOLLOWER, Role.PROCESS, Role.LAUNCHER, Role.OBSERVER
AGENTS = frozenset({_F, _K})
PUT, QUERY, TOKEN = Transport.PUT, Transport.QUERY, Transport.TOKEN

ROWS: tuple[Row, ...] = (
    Row("state", (State,), "state", "state/<I>", frozenset({_P}), AGENTS, MAX_PAYLOAD_BYTES, PUT),
    Row("states", (Batch,), "states", "states/<Z>", frozenset({_P}), frozenset({_K}), BATCH_MAX_BYTES, PUT,
        batch_of="state"),
    Row("sliding", (Sliding, Batch), "sliding", "sliding/<I>", AGENTS, AGENTS, MAX_PAYLOAD_BYTES, PUT),
    Row("slidings", (Batch,), "slidings", "slidings/<Z>", frozenset({_K}), frozenset({_K}), BATCH_MAX_BYTES, PUT,
        batch_of="sliding"),
    Row("held", (), "held", "held/<I>", AGENTS, frozenset({_F}), SESSION_ID_MAX_BYTES, PUT),
    Row("control", (Control,), "control", "control/<I>", AGENTS, frozenset({_P}), MAX_PAYLOAD_BYTES, PUT),
    Row("controls", (Batch,), "controls", "controls/<Z>", frozenset({_K}), frozenset({_P}), BATCH_MAX_BYTES, PUT,
        batch_of="control"),
    Row("checkpoint", (Checkpoint,), "checkpoint", "checkpoint/<I>", AGENTS, frozenset({_P}), CHECKPOINT_MAX_BYTES,
        PUT),
    Row("restore", (Checkpoint,), "checkpoint", "checkpoint/<I>", AGENTS, frozenset({_P}), CHECKPOINT_MAX_BYTES,
        QUERY, Query(SCENARIO_QUERY_TIMEOUT_S, "the plant's session, signed for the challenge")),
    Row("progress", (Progress,), "progress", "progress", frozenset({_P}), frozenset({_L, _O}), MAX_PAYLOAD_BYTES, PUT,
        public=True),
    Row("stop", (Stop,), "stop", "stop", frozenset({_P}), AGENTS, MAX_PAYLOAD_BYTES, PUT),
    Row("scenario", (), "scenario", "scenario", AGENTS | {_O}, frozenset({_P}), AGENT_MAX_MESSAGE_BYTES, QUERY,
        Query(SCENARIO_QUERY_TIMEOUT_S, "one session's, signed for the challenge (two answering: refused)"),
        public=True),
    Row("live", (), "live", "live", AGENTS | {_O}, frozenset({_P}), LIVE_MAX_BYTES, QUERY,
        Query(LIVE_QUERY_TIMEOUT_S, "the plant's session, signed for the challenge"), public=True),
    Row("ping", (Ping, Pong), "report", "report/<I>", frozenset({_P}), AGENTS, MAX_PAYLOAD_BYTES, QUERY,
        Query(PING_TIMEOUT_S, "the follower's session (its first Pong names it), signed for the challenge")),
    Row("report", (ReportRequest, LinkReport), "report", "report/<I>", frozenset({_P}), AGENTS, MAX_REPORT_BYTES,
        QUERY, Query(REPORT_TIMEOUT_S, "the follower's session, signed for the challenge")),
    Row("fault", (), "fault", "fault/<n>", frozenset({_P}), frozenset({_L}), MAX_PAYLOAD_BYTES, QUERY,
        Query(FAULT_TIMEOUT_S, "a holder of the run key (the launcher), signed for the challenge")),
    Row("alive_plant", (), "alive_plant", "alive/plant", frozenset({_P}), AGENTS | {_O}, None, TOKEN, signed=False,
        public=True),
    Row("alive_agent", (), "alive_agent", "alive/agent/<I>", AGENTS, AGENTS | {_P, _O}, None, TOKEN, signed=False,
        public=True),
)

_BY_NAME = {r.name: r for r in ROWS}


def row(name: str) -> Row:
    return _BY_NAME[name]


def handler(r: Row) -> str:
    """The name of the method of a process adapter that takes this kind in."""
    return f"on_{r.name}"


def sent_by(role: Role, transport: Transport | None = None) -> list[Row]:
    """The rows ``role`` puts, queries or declares a token on (of one transport, if given)."""
    return [r for r in ROWS if role in r.senders and transport in (None, r.transport)]


def received_by(role: Role, transport: Transport | None = None) -> list[Row]:
    """The rows ``role`` subscribes to, answers or watches (of one transport, if given)."""
    return [r for r in ROWS if role in r.receivers and transport in (None, r.transport)]


def subscribed_by(role: Role) -> list[Row]:
    return received_by(role, PUT)


def answered_by(role: Role) -> list[Row]:
    """The queries ``role`` answers. Two rows may share a key (``ping`` and ``report`` on
    ``report/<I>``): one queryable there answers both, by the query's payload."""
    return received_by(role, QUERY)


def key_pattern(r: Row, run_id: str = "<run>") -> str:
    """The row's key as docs/PROTOCOL.md shows it: ``sff/<run>/control/<I>``."""
    return f"sff/{run_id}/{r.pattern}"


def wildcard(r: Row, run_id: str = "*") -> str:
    """A key expression for every key of the row in a run (all runs with "*"): ``sff/*/control/*``."""
    head, _, last = key_pattern(r, run_id).rpartition("/")
    return f"{head}/*" if last.startswith("<") else key_pattern(r, run_id)


def key_of(r: Row, run_id: str, variable: int | str | None = None) -> str:
    """One key of the row, made by its ``Keys`` method (a follower id, a session id or a fault's
    name for a row whose key has one)."""
    made = getattr(Keys(run_id), r.key)
    return made(variable) if r.variable is not None else made


TOKEN_EVENTS = ("alive", "gone")  # what bus.inbox makes of a token appearing and vanishing


def dispatch_table(adapter, role: Role, replies: tuple[str, ...] = ()) -> dict:
    """Event kind -> the adapter's handler, by name: ``on_<row>`` for every row ``role`` subscribes
    to, ``on_token`` for the tokens it watches, ``on_<kind>`` for the events of the answers to its
    own queries (``replies``). A row without its handler is an AttributeError when the adapter is
    made, not a message dropped at run time."""
    table = {r.name: getattr(adapter, handler(r)) for r in subscribed_by(role)}
    if received_by(role, TOKEN):
        table.update(dict.fromkeys(TOKEN_EVENTS, adapter.on_token))
    table.update({kind: getattr(adapter, f"on_{kind}") for kind in replies})
    return table


def queryables(role: Role) -> dict[str, str]:
    """The keys (``Keys`` methods) ``role`` declares a queryable on -> the adapter's method that
    answers there, ``answer_<key>`` (one queryable answers every row on a key: ``ping`` and
    ``report`` on ``report/<I>``)."""
    return {r.key: f"answer_{r.key}" for r in answered_by(role)}
