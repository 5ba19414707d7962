"""Every message that travels on a run's keys: fields, units, key expression, msgpack codec.

Each message is a msgpack array whose first element is the message's tag; the decoder checks
the tag, the length, the type of every field (integers are integers, floats are finite floats)
and raises ``MessageRejected`` for anything else. Nothing a decoder is given can raise any
other exception. Key expressions are in ``bus.keys``.

The wire protocol (docs/PROTOCOL.md) has a version, ``PROTOCOL_VERSION``: an agent names it in
the attachment of its scenario query and the plant in its reply; either refuses the other's.

    tag  message   key                          direction
    1    State     sff/<run>/state/<i>           plant -> agent i
    2    Sliding   sff/<run>/sliding/<j>         agent j -> its graph neighbours
    3    Control   sff/<run>/control/<i>         agent i -> plant
    4    Progress  sff/<run>/progress            plant -> launcher / observers
    5    Stop      sff/<run>/stop                plant -> everyone (the run is over)
    6    LinkReport sff/<run>/report/<i>         agent i -> plant (a reply, at the end)
    7    Checkpoint sff/<run>/checkpoint/<i>     agent i -> plant (W_i, periodically); the plant
                                                 answers a restarted agent's query on the same key
    8    Ping      sff/<run>/report/<i>          plant -> agent i (a query's payload: are you there?)
    9    Pong      sff/<run>/report/<i>          agent i -> plant (the reply to a Ping)
    10   ReportRequest sff/<run>/report/<i>      plant -> agent i (a query's payload, every
                                                 plant.link_report_steps: what it holds, send the rest)
    11   Batch     sff/<run>/states/<z>          plant -> the process of session z (its States)
                   sff/<run>/controls/<z>        process z -> plant (its Controls)
                   sff/<run>/slidings/<z>        process z -> the processes that take Batches (its s_i)
                   sff/<run>/sliding/<i>         agent i -> its neighbours that read held Slidings (its
                                                 s_i of several steps)
    -    session id sff/<run>/held/<i>        agent i -> its neighbours: its process (that session)
                                                 reads held Slidings
"""

from __future__ import annotations

import json
import math
import sys
import threading
from array import array
from dataclasses import dataclass
from typing import ClassVar

import msgpack

MAX_PAYLOAD_BYTES = 4096
MAX_FOLLOWERS = 1000  # of a run (the State's membership bitmap has a bit for each)
LIVE_MAX_BYTES = 8 * MAX_FOLLOWERS  # the plant's answer on `live`: a JSON list of up to 1,000 ids of up to 4 digits
PROTOCOL_VERSION = 2
PROTOCOL_PREFIX = "sff-protocol="


def protocol_attachment(version: int = PROTOCOL_VERSION, **fields: bytes | None) -> bytes:
    """The attachment of a scenario query and of its reply: ``sff-protocol=<version>`` and, as
    ``;name=<hex>``, the fields given: the query's ``challenge``, the reply's ``nonce`` (the run
    instance) and, in a keyed run (``bus.auth``), its ``mac``."""
    text = f"{PROTOCOL_PREFIX}{version}" + "".join(f";{name}={value.hex()}" for name, value in fields.items()
                                                   if value is not None)
    return text.encode()


def protocol_fields(attachment) -> dict[str, str]:
    """What a scenario query's or reply's attachment says: ``version`` (``"none"`` when it names
    none, ``"unreadable"`` when it is not text) and each ``name=value`` after it (as text)."""
    try:
        text = attachment.to_bytes().decode() if attachment is not None else ""
    except (UnicodeDecodeError, AttributeError):
        return {"version": "unreadable"}
    head, *rest = text[:1000].split(";")
    fields = dict(part.partition("=")[::2] for part in rest if "=" in part)
    fields["version"] = head[len(PROTOCOL_PREFIX):][:20] if head.startswith(PROTOCOL_PREFIX) else "none"
    return fields


SCENARIO_JSON = b"json"  # a scenario query's ``format`` field: the reply may be JSON instead of TOML


def scenario_as_json(data: dict) -> bytes | None:
    """The resolved scenario (parsed TOML) as the JSON a scenario query with ``format=json`` gets:
    the same values (floats written to round-trip), read in a twentieth of the time at 1,000
    followers; None where JSON cannot carry them (a TOML date), and the reply stays TOML."""
    try:
        return json.dumps(data, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        return None


def hex_field(fields: dict[str, str], name: str, length: int) -> bytes | None:
    """A field of ``protocol_fields`` as ``length`` bytes, or None if absent or malformed."""
    try:
        value = bytes.fromhex(fields.get(name, ""))
    except ValueError:
        return None
    return value if len(value) == length else None


_local = threading.local()


def _pack(items: list) -> bytes:
    """msgpack of a per-step message with a Packer kept per thread (packb builds one per call)."""
    packer = getattr(_local, "packer", None)
    if packer is None:
        packer = _local.packer = msgpack.Packer(autoreset=True)
    return packer.pack(items)
MAX_STEP = 2**53


class MessageRejected(Exception):
    """A payload that is not a valid message of the expected type."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(f"{kind}: {reason}")
        self.kind = kind
        self.reason = reason


def _int(value: object, name: str, kind: str, low: int = 0, high: int = MAX_STEP) -> int:
    if type(value) is not int or not low <= value <= high:
        raise MessageRejected(kind, f"{name} must be an integer in [{low}, {high}], found {value!r:.40}")
    return value


def _float(value: object, name: str, kind: str) -> float:
    if type(value) is not float or not math.isfinite(value):
        raise MessageRejected(kind, f"{name} must be a finite float, found {value!r:.40}")
    return value


def _floats(values: list, name: str, kind: str) -> tuple[float, ...]:
    for v in values:
        if type(v) is not float or not math.isfinite(v):
            raise MessageRejected(kind, f"{name} must be finite floats, found {v!r:.40}")
    return tuple(values)


def _bitmap(value: object, name: str, kind: str, max_bytes: int = MAX_FOLLOWERS // 8) -> bytes:
    if type(value) is not bytes or len(value) > max_bytes:
        raise MessageRejected(kind, f"{name} must be a bitmap of at most {max_bytes} bytes, found {value!r:.40}")
    return value


def _unpack(payload: bytes, kind: str, tag: int, length: int | tuple[int, ...], max_bytes: int = MAX_PAYLOAD_BYTES) -> list:
    """The items of a message of one of the ``length``s (a message with optional fields has two)."""
    if len(payload) > max_bytes:
        raise MessageRejected(kind, f"payload of {len(payload)} bytes exceeds {max_bytes}")
    try:
        items = msgpack.unpackb(payload, raw=False, use_list=True, strict_map_key=True)
    except Exception as error:  # msgpack raises many types on garbage; all mean the same here
        raise MessageRejected(kind, f"not msgpack ({type(error).__name__})") from None
    lengths = (length,) if type(length) is int else length
    if type(items) is not list or len(items) not in lengths:
        raise MessageRejected(kind, f"expected an array of {' or '.join(map(str, lengths))} items, found "
                                    f"{type(items).__name__}")
    if items[0] != tag or type(items[0]) is not int:
        raise MessageRejected(kind, f"expected tag {tag}, found {items[0]!r:.40}")
    return items


@dataclass(frozen=True, slots=True)
class State:
    """The plant's state of one follower at step k (before the step's thrust is applied)."""

    KIND: ClassVar[str] = "state"
    TAG: ClassVar[int] = 1
    step: int
    time_s: float
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    present: bytes = b""  # bit n (byte n // 8, bit n % 8) set: the n-th follower (scenario order) takes part; b"" = all

    def encode(self) -> bytes:
        return _pack([self.TAG, self.step, self.time_s, *self.position_m, *self.velocity_m_s, self.present])

    @classmethod
    def decode(cls, payload: bytes) -> State:
        m = _unpack(payload, cls.KIND, cls.TAG, 10)
        return cls(
            _int(m[1], "step", cls.KIND),
            _float(m[2], "time_s", cls.KIND),
            _floats(m[3:6], "position_m", cls.KIND),
            _floats(m[6:9], "velocity_m_s", cls.KIND),
            _bitmap(m[9], "present", cls.KIND),
        )


@dataclass(frozen=True, slots=True)
class Sliding:
    """Follower j's sliding variable s_j (13) at step k: put once per step on ``sliding/j``, where
    every neighbour whose law uses s_j subscribes (one put reaches them all).

    The send time on the wire is the Zenoh HLC timestamp of the sample (not in the payload).
    ``sequence`` increases strictly with each new message of the sender (sff agents send the
    step, so a restarted agent's messages are never taken for replays); a repeat of the last
    one, unchanged, is ignored.
    """

    KIND: ClassVar[str] = "sliding"
    TAG: ClassVar[int] = 2
    sender: int
    step: int
    time_s: float
    sequence: int
    sliding_m: tuple[float, float, float]

    def encode(self) -> bytes:
        return _pack([self.TAG, self.sender, self.step, self.time_s, self.sequence, *self.sliding_m])

    @classmethod
    def decode(cls, payload: bytes) -> Sliding:
        m = _unpack(payload, cls.KIND, cls.TAG, 8)
        return cls(
            _int(m[1], "sender", cls.KIND, 1, 9999),
            _int(m[2], "step", cls.KIND),
            _float(m[3], "time_s", cls.KIND),
            _int(m[4], "sequence", cls.KIND),
            _floats(m[5:8], "sliding_m", cls.KIND),
        )


@dataclass(frozen=True, slots=True)
class Control:
    """Follower i's commanded thrust for step k, with what the plant records of the agent."""

    KIND: ClassVar[str] = "control"
    TAG: ClassVar[int] = 3
    sender: int
    step: int
    thrust_n: tuple[float, float, float]  # commanded u_i (14)/(43), before the thrust limit
    sliding_m: tuple[float, float, float]  # s_i(k)
    network_output_m_s2: tuple[float, float, float]  # W_i zeta (11), the network's estimate of F_i
    weights_norm: float  # |W_i|_F
    nn_active: bool  # mu_i(t) of (15)
    messages_sent: int  # the agent's running totals
    messages_rejected: int
    # Optional, all three or none (an agent without a navigation filter, or a foreign one, sends none):
    # the filter's estimate of the state of step k, q_i and q_i', and its covariance P's 21 distinct
    # entries row by row (P[0,0], P[0,1], ..., P[5,5]; m^2, m^2/s, m^2/s^2).
    position_estimate_m: tuple[float, float, float] | None = None
    velocity_estimate_m_s: tuple[float, float, float] | None = None
    covariance: tuple[float, ...] | None = None

    LENGTH: ClassVar[int] = 16
    LENGTH_WITH_ESTIMATE: ClassVar[int] = 16 + 3 + 3 + 21

    def encode(self) -> bytes:
        items = [
            self.TAG, self.sender, self.step, *self.thrust_n, *self.sliding_m, *self.network_output_m_s2,
            self.weights_norm, self.nn_active, self.messages_sent, self.messages_rejected,
        ]
        if self.covariance is not None:
            items += [*self.position_estimate_m, *self.velocity_estimate_m_s, *self.covariance]
        return _pack(items)

    @classmethod
    def decode(cls, payload: bytes) -> Control:
        m = _unpack(payload, cls.KIND, cls.TAG, (cls.LENGTH, cls.LENGTH_WITH_ESTIMATE))  # without, with the estimate
        if type(m[13]) is not bool:
            raise MessageRejected(cls.KIND, f"nn_active must be a boolean, found {m[13]!r:.40}")
        estimate = (_floats(m[16:19], "position_estimate_m", cls.KIND), _floats(m[19:22], "velocity_estimate_m_s", cls.KIND),
                    _floats(m[22:43], "covariance", cls.KIND)) if len(m) > cls.LENGTH else (None, None, None)
        return cls(
            _int(m[1], "sender", cls.KIND, 1, 9999),
            _int(m[2], "step", cls.KIND),
            _floats(m[3:6], "thrust_n", cls.KIND),
            _floats(m[6:9], "sliding_m", cls.KIND),
            _floats(m[9:12], "network_output_m_s2", cls.KIND),
            _float(m[12], "weights_norm", cls.KIND),
            m[13],
            _int(m[14], "messages_sent", cls.KIND),
            _int(m[15], "messages_rejected", cls.KIND),
            *estimate,
        )


@dataclass(frozen=True, slots=True)
class Progress:
    """The plant's progress, published a few times a second."""

    KIND: ClassVar[str] = "progress"
    TAG: ClassVar[int] = 4
    step: int  # steps completed
    steps_total: int
    time_s: float
    stepping_time_s: float = 0.0  # wall time spent stepping so far (start-up excluded)
    messages_rejected: int = 0  # by the plant, so far
    deadline_misses: int = 0  # real-time mode, all followers, so far
    worst_position_error_m: float = 0.0  # max_i |e_i1| at the step

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, self.step, self.steps_total, self.time_s, self.stepping_time_s,
                              self.messages_rejected, self.deadline_misses, self.worst_position_error_m])

    @classmethod
    def decode(cls, payload: bytes) -> Progress:
        m = _unpack(payload, cls.KIND, cls.TAG, 8)
        return cls(_int(m[1], "step", cls.KIND), _int(m[2], "steps_total", cls.KIND), _float(m[3], "time_s", cls.KIND),
                   _float(m[4], "stepping_time_s", cls.KIND), _int(m[5], "messages_rejected", cls.KIND),
                   _int(m[6], "deadline_misses", cls.KIND), _float(m[7], "worst_position_error_m", cls.KIND))


@dataclass(frozen=True, slots=True)
class Stop:
    """The run is over (completed, interrupted or failed); every process exits."""

    KIND: ClassVar[str] = "stop"
    TAG: ClassVar[int] = 5
    step: int
    status: str

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, self.step, self.status])

    @classmethod
    def decode(cls, payload: bytes) -> Stop:
        m = _unpack(payload, cls.KIND, cls.TAG, 3)
        if type(m[2]) is not str or len(m[2]) > 200:
            raise MessageRejected(cls.KIND, f"status must be a short string, found {m[2]!r:.40}")
        return cls(_int(m[1], "step", cls.KIND), m[2])


@dataclass(frozen=True, slots=True)
class Ping:
    """The plant asks a follower whether it is there (the payload of a query on its ``report``
    key). ``step`` is the step whose controls the plant awaits (0 before step 0): a follower whose
    latest Sliding or Control is for that step puts it again, in case it was lost on the way."""

    KIND: ClassVar[str] = "ping"
    TAG: ClassVar[int] = 8
    step: int

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, self.step])

    @classmethod
    def decode(cls, payload: bytes) -> Ping:
        m = _unpack(payload, cls.KIND, cls.TAG, 2)
        return cls(_int(m[1], "step", cls.KIND))


@dataclass(frozen=True, slots=True)
class Pong:
    """A follower's answer to a Ping: it is there, and the step of the newest State it holds
    (-1 before its first), so that the plant can put a State that was lost on the way again."""

    KIND: ClassVar[str] = "pong"
    TAG: ClassVar[int] = 9
    sender: int
    state_step: int

    batched: bool = False  # the answering process takes its states and sends its controls in Batches

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, self.sender, self.state_step] + ([True] if self.batched else []))

    @classmethod
    def decode(cls, payload: bytes) -> Pong:
        try:
            m = _unpack(payload, cls.KIND, cls.TAG, 3)
        except MessageRejected:
            m = _unpack(payload, cls.KIND, cls.TAG, 4)  # with the fourth item, batched
            if type(m[3]) is not bool:
                raise MessageRejected(cls.KIND, f"batched must be a boolean, found {m[3]!r:.40}") from None
        return cls(_int(m[1], "sender", cls.KIND, 1, 9999), _int(m[2], "state_step", cls.KIND, -1),
                   len(m) == 4 and m[3])


BATCH_MAX_BYTES = 2**19  # 1,000 Controls (of at most 400 bytes with a filter's estimate) or States
CHECKPOINT_MAX_BYTES = 64 * 1024  # W_i of a network of up to 1,000 basis functions per axis


@dataclass(frozen=True, slots=True)
class Batch:
    """The messages of one step for the followers of one agent process, in one put: on
    ``states/<Z>`` the plant's States for the followers of the process whose Zenoh session is Z,
    on ``controls/<Z>`` that process's Controls, on ``slidings/<Z>`` its followers' Slidings for
    the other processes that take Batches. ``messages[n]`` is exactly the message that would have
    gone on follower ``followers[n]``'s own key (``state/I``, ``control/I``, ``sliding/I``), and
    is read as if it had come there."""

    KIND: ClassVar[str] = "batch"
    TAG: ClassVar[int] = 11
    followers: tuple[int, ...]
    messages: tuple[bytes, ...]

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, list(self.followers), list(self.messages)])

    @classmethod
    def decode(cls, payload: bytes) -> Batch:
        m = _unpack(payload, cls.KIND, cls.TAG, 3, BATCH_MAX_BYTES)
        followers, messages = m[1], m[2]
        if type(followers) is not list or type(messages) is not list or len(followers) != len(messages) \
                or len(messages) > MAX_FOLLOWERS:
            raise MessageRejected(cls.KIND, f"expected two arrays of the same length, at most {MAX_FOLLOWERS}")
        for fid, message in zip(followers, messages):
            _int(fid, "follower", cls.KIND, 1, 9999)
            if type(message) is not bytes or len(message) > MAX_PAYLOAD_BYTES:
                raise MessageRejected(cls.KIND, f"each message must be a bin of at most {MAX_PAYLOAD_BYTES} bytes")
        return cls(tuple(followers), tuple(messages))


HELD_PREFIX = Batch((), ()).encode()[:2]  # a Batch's first two bytes (an array of 3, tag 11): a Sliding's are an array of 8's


REPORT_REQUEST_MAX_BYTES = 2**19  # 10,000 links of three integers


@dataclass(frozen=True)
class ReportRequest:
    """The plant asks follower i, while the run goes on, for what it measured on its links since
    what the plant holds: ``held`` has one ``(sender, received, delivered)`` per link the plant
    has records of, the number of receptions and deliveries of link sender -> i it has written
    (of this process of follower i: a restarted one counts from 0 again). The agent forgets those
    and answers a LinkReport of the rest. (An agent that ignores the request keeps everything
    for the query at the end, which has no payload.)"""

    KIND: ClassVar[str] = "report_request"
    TAG: ClassVar[int] = 10
    step: int
    held: tuple[tuple[int, int, int], ...] = ()

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, self.step, [list(h) for h in self.held]])

    @classmethod
    def decode(cls, payload: bytes) -> ReportRequest:
        m = _unpack(payload, cls.KIND, cls.TAG, 3, REPORT_REQUEST_MAX_BYTES)
        if type(m[2]) is not list or len(m[2]) > 10_000:
            raise MessageRejected(cls.KIND, "held must be a list of [sender, received, delivered]")
        held = []
        for entry in m[2]:
            if type(entry) is not list or len(entry) != 3:
                raise MessageRejected(cls.KIND, "held must be a list of [sender, received, delivered]")
            held.append((_int(entry[0], "sender", cls.KIND, 1, 9999), _int(entry[1], "received", cls.KIND),
                         _int(entry[2], "delivered", cls.KIND)))
        return cls(_int(m[1], "step", cls.KIND), tuple(held))


def decode_report_query(payload: bytes) -> Ping | ReportRequest | None:
    """The payload of the plant's query on ``report/i``: a Ping, a ReportRequest, or nothing (the
    request for the whole report at the end of the run: None)."""
    if not payload:
        return None
    if len(payload) >= 2 and payload[0] == 0x93 and payload[1] == ReportRequest.TAG:  # [10, ...] of 3 items
        return ReportRequest.decode(payload)
    return Ping.decode(payload)


MAX_REPORT_BYTES = 64 * 2**20
_REPORT_ARRAYS = {
    "received_send_step": "<i8", "imposed_delay_s": "<f8", "transport_latency_s": "<f8", "fate": "i1",
    "delivered_send_step": "<i8", "delivered_step": "<i8",
}


def _packed(values, dtype: str) -> bytes:
    """Little-endian bytes of an ``array.array`` (as the agents keep them) or of a numpy array."""
    if isinstance(values, array) and values.itemsize == int(dtype[-1]):
        if sys.byteorder == "little":
            return values.tobytes()
        swapped = array(values.typecode, values)
        swapped.byteswap()
        return swapped.tobytes()
    import numpy as np

    return np.asarray(values).astype(dtype).tobytes()


@dataclass(frozen=True, eq=False)
class LinkReport:
    """What one receiver measured on each of its incoming links and the plant does not hold yet,
    the answer to a ReportRequest while the run goes on and to the plant's query at the end (key
    sff/<run>/report/<i>, a queryable of agent i).

    Per message received: its send step, imposed delay (s, sim time), transport latency (s, wall
    clock, receiver HLC minus sender HLC) and fate (0 delivered, 1 lost, 2 delivered and
    duplicated); per delivery: the send step and the delivery step. ``received_from`` and
    ``delivered_from`` (0 if absent) are the indices, in the link's whole series, of the first
    reception and delivery the report holds.
    """

    KIND: ClassVar[str] = "link_report"
    TAG: ClassVar[int] = 6
    receiver: int
    links: tuple[dict, ...]
    events: str = "[]"  # JSON: the receiver's view of its neighbours going and coming back

    def encode(self) -> bytes:
        links = []
        for link in self.links:
            entry = {k: link[k] for k in ("sender", "receiver", "duplicates_discarded", "out_of_order")}
            entry.update({k: link.get(k, 0) for k in ("received_from", "delivered_from")})
            for name, dtype in _REPORT_ARRAYS.items():
                entry[name] = _packed(link[name], dtype)
            links.append(entry)
        return msgpack.packb([self.TAG, self.receiver, links, self.events], use_bin_type=True)

    @staticmethod
    def size_limit(steps: int, links_per_receiver: int) -> int:
        """The largest report a run of ``steps`` can produce: 41 bytes per message and link, with
        a margin. A long run's links are never refused for size, and a short run's plant takes in
        no message much larger than its reports could be."""
        return 64 * steps * max(1, links_per_receiver) + 2**20

    @classmethod
    def decode(cls, payload: bytes, max_bytes: int = MAX_REPORT_BYTES) -> LinkReport:
        import numpy as np

        kind = cls.KIND
        items = _unpack(payload, kind, cls.TAG, 4, max_bytes)
        if type(items[2]) is not list or type(items[3]) is not str:
            raise MessageRejected(kind, "expected [tag, receiver, links, events]")
        receiver = _int(items[1], "receiver", kind, 1, 9999)
        links = []
        for entry in items[2]:
            if type(entry) is not dict:
                raise MessageRejected(kind, "a link entry is not a map")
            link = {
                "sender": _int(entry.get("sender"), "sender", kind, 1, 9999),
                "receiver": _int(entry.get("receiver"), "receiver", kind, 1, 9999),
                "duplicates_discarded": _int(entry.get("duplicates_discarded"), "duplicates_discarded", kind),
                "out_of_order": _int(entry.get("out_of_order"), "out_of_order", kind),
                "received_from": _int(entry.get("received_from", 0), "received_from", kind),
                "delivered_from": _int(entry.get("delivered_from", 0), "delivered_from", kind),
            }
            for name, dtype in _REPORT_ARRAYS.items():
                raw = entry.get(name)
                width = np.dtype(dtype).itemsize
                if type(raw) is not bytes or len(raw) % width:
                    raise MessageRejected(kind, f"{name} must be packed {dtype} bytes")
                link[name] = np.frombuffer(raw, dtype=dtype)
            n = len(link["received_send_step"])
            if not all(len(link[k]) == n for k in ("imposed_delay_s", "transport_latency_s", "fate")):
                raise MessageRejected(kind, "per-reception arrays differ in length")
            if len(link["delivered_send_step"]) != len(link["delivered_step"]):
                raise MessageRejected(kind, "per-delivery arrays differ in length")
            if not (np.all(np.isfinite(link["imposed_delay_s"])) and np.all(np.isfinite(link["transport_latency_s"]))):
                raise MessageRejected(kind, "delays must be finite")
            if np.any(link["fate"] < 0) or np.any(link["fate"] > 2):
                raise MessageRejected(kind, "fate must be 0, 1 or 2")
            if np.any(link["received_send_step"] < 0) or np.any(link["delivered_step"] < link["delivered_send_step"]):
                raise MessageRejected(kind, "steps must be >= 0 and deliveries not before their send step")
            if link["receiver"] != receiver:
                raise MessageRejected(kind, f"a link to {link['receiver']} in the report of {receiver}")
            links.append(link)
        try:
            events = json.loads(items[3])
        except ValueError:
            raise MessageRejected(kind, "events are not JSON") from None
        if type(events) is not list or not all(type(e) is dict for e in events):
            raise MessageRejected(kind, "events must be a list of objects")
        return cls(receiver, tuple(links), items[3])


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """Follower i's adaptive state at a step: the network weights W_i (3 x m, row-major)."""

    KIND: ClassVar[str] = "checkpoint"
    TAG: ClassVar[int] = 7
    sender: int
    step: int
    weights: tuple[float, ...]

    def encode(self) -> bytes:
        return msgpack.packb([self.TAG, self.sender, self.step, list(self.weights)])

    @classmethod
    def decode(cls, payload: bytes) -> Checkpoint:
        m = _unpack(payload, cls.KIND, cls.TAG, 4)
        if type(m[3]) is not list or not 3 <= len(m[3]) <= 3 * 1000 or len(m[3]) % 3:
            raise MessageRejected(cls.KIND, "weights must be a list of 3 m floats")
        return cls(_int(m[1], "sender", cls.KIND, 1, 9999), _int(m[2], "step", cls.KIND), _floats(m[3], "weights", cls.KIND))
