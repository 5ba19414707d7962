"""Network emulation of the sliding-variable links: delays, loss, duplication, reordering, partitions.

Every directed link j -> i (sender j, receiver i) has a model built from the scenario's
``[network]`` section. The receiver applies it to each message it takes off the wire, in lockstep
semantics (DESIGN.md). When a message becomes visible depends on ``network.delay_reference``:

* ``"receive"`` (the paper's s_j(t - T_ij(t)), the default): the delay is a function of the
  receiver's time; at step k the receiver uses the newest message sent at or before
  t_k - T_ij(t_k), so a message sent at t is visible from the first step k with
  t_k - T_ij(t_k) >= t (exactly the paper's term while dT/dt < 1, Remark 3);
* ``"send"``: the delay is a function of the sender's time; a message sent at t is visible from
  the first step k with t_k >= t + T_ij(t).

Random delays are drawn per message under "send" and per receiving step under "receive". A lost
message is never delivered; duplicate copies and copies overtaken by
newer ones are recognised by sequence number; the receiver uses the newest delivered message by
send time and, before the first one, the initial value zero (the paper's delayed term
s_j(t - T_ij) with s_j = 0 before the run, as the integral in its Lyapunov function (46)
implies).

Everything is deterministic for a given seed: each link draws its random numbers from its own
stream (seeded by the run's seed and the link's ends), indexed by the message's sequence
number, so the outcome does not depend on the machine, the process schedule or arrival order.
Plain Python; numpy is imported only by the models that draw random numbers or replay a trace,
so an agent on ideal links runs without it. Nothing here imports zenoh.
"""

from __future__ import annotations

import heapq
import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy only for the type names: an agent process without traces never imports it
    import numpy as np

# Purposes of the per-link random streams.
DELAY, LOSS, DUPLICATE, REORDER, DUPLICATE_DELAY = range(5)  # purposes of the streams
_BLOCK = 4096


class DrawStream:
    """Uniform draws u[0], u[1], ... of one link and purpose, computed in blocks on demand."""

    def __init__(self, seed: int, sender: int, receiver: int, purpose: int) -> None:
        import numpy as np

        self._np = np
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, sender, receiver, purpose])))
        self._values = np.empty(0)

    def __getitem__(self, index: int) -> float:
        while index >= len(self._values):
            self._values = self._np.concatenate((self._values, self._rng.random(_BLOCK)))
        return float(self._values[index])


# -- delay models -----------------------------------------------------------------------------
class DelayModel:
    """T_ij for the message with sequence number ``seq`` sent at ``time_s`` (seconds, >= 0)."""

    max_rate: float = 0.0  # a bound on dT/dt (h_ij of Remark 3); inf for jitter

    def delay_s(self, time_s: float, seq: int) -> float:
        raise NotImplementedError


@dataclass
class NoDelay(DelayModel):
    def delay_s(self, time_s: float, seq: int) -> float:
        return 0.0


@dataclass
class ConstantDelay(DelayModel):
    value_s: float

    def delay_s(self, time_s: float, seq: int) -> float:
        return self.value_s


@dataclass
class SinusoidDelay(DelayModel):
    """T(t) = c + A sin(omega t + phi), the form of the paper's (51)."""

    c_s: float
    amplitude_s: float
    omega_rad_s: float
    phase_rad: float = 0.0

    @property
    def max_rate(self) -> float:  # type: ignore[override]
        return abs(self.amplitude_s * self.omega_rad_s)

    def delay_s(self, time_s: float, seq: int) -> float:
        return max(0.0, self.c_s + self.amplitude_s * math.sin(self.omega_rad_s * time_s + self.phase_rad))


@dataclass
class JitterDelay(DelayModel):
    """Independent random delays: uniform(low, high), normal(mean, std) truncated at 0, or
    log-normal(mu, sigma of the underlying normal)."""

    distribution: str
    a: float
    b: float
    draws: DrawStream
    max_rate: float = math.inf

    def delay_s(self, time_s: float, seq: int) -> float:
        u = self.draws[seq]
        if self.distribution == "uniform":
            return self.a + (self.b - self.a) * u
        if self.distribution == "normal":  # truncated at 0, sampled from the upper tail (exact far out)
            from scipy.special import ndtr, ndtri

            tail = max((1.0 - u) * float(ndtr(self.a / self.b)), 1e-300)  # P(T > t) = (1 - u) P(T > 0)
            return max(0.0, self.a - self.b * float(ndtri(tail)))
        from scipy.special import ndtri  # log-normal

        return float(math.exp(self.a + self.b * float(ndtri(min(max(u, 1e-300), 1.0 - 1e-16)))))


@dataclass
class TraceDelay(DelayModel):
    """Replay of a measured (time, delay) trace, linearly interpolated; after its end it loops
    or holds the last value."""

    times_s: np.ndarray
    delays_s: np.ndarray
    at_end: str = "hold"  # or "loop"

    @property
    def max_rate(self) -> float:  # type: ignore[override]
        import numpy as np

        if len(self.times_s) < 2:
            return 0.0
        return float(np.max(np.abs(np.diff(self.delays_s) / np.diff(self.times_s))))

    def delay_s(self, time_s: float, seq: int) -> float:
        import numpy as np

        t = time_s
        start, end = float(self.times_s[0]), float(self.times_s[-1])
        if self.at_end == "loop" and end > start and t > end:
            t = start + (t - start) % (end - start)
        return float(np.interp(t, self.times_s, self.delays_s))


def read_trace(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A CSV of (time_s, delay_s) rows, optionally with a header line; sorted by time."""
    import csv

    import numpy as np

    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ValueError(f"cannot read the trace file {path} ({error.strerror})") from None
    rows = [r for r in csv.reader(text.splitlines()) if r and not r[0].lstrip().startswith("#")]
    if rows and not _is_number(rows[0][0]):
        rows = rows[1:]  # header
    if not rows:
        raise ValueError(f"trace file {path} has no (time, delay) rows")
    values = []
    for n, row in enumerate(rows, start=1):
        if len(row) < 2 or not (_is_number(row[0]) and _is_number(row[1])):
            raise ValueError(f"trace file {path}, data row {n}: expected two numbers (time_s, delay_s), found {row!r}")
        values.append((float(row[0]), float(row[1])))
    times, delays = np.array(values).T
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(delays))):
        raise ValueError(f"trace file {path}: times and delays must be finite")
    if np.any(np.diff(times) <= 0):
        bad = int(np.argmax(np.diff(times) <= 0)) + 2
        raise ValueError(f"trace file {path}: times must be strictly increasing (data row {bad} is not)")
    if np.any(delays < 0):
        raise ValueError(f"trace file {path}: delays must be >= 0, found {float(delays.min())}")
    return times, delays


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# -- loss models ------------------------------------------------------------------------------
class LossModel:
    def lost(self, seq: int) -> bool:
        raise NotImplementedError

    expected_rate: float = 0.0


@dataclass
class NoLoss(LossModel):
    def lost(self, seq: int) -> bool:
        return False


@dataclass
class BernoulliLoss(LossModel):
    p: float
    draws: DrawStream

    @property
    def expected_rate(self) -> float:  # type: ignore[override]
        return self.p

    def lost(self, seq: int) -> bool:
        return self.draws[seq] < self.p


@dataclass
class GilbertElliottLoss(LossModel):
    """Two-state bursty loss: good -> bad with p_gb, bad -> good with p_bg per message; a message
    is lost with loss_good in the good state and loss_bad in the bad state. The state sequence is
    a function of the sequence numbers only (it starts good)."""

    p_gb: float
    p_bg: float
    loss_good: float
    loss_bad: float
    draws: DrawStream  # two draws per message: transition, then loss
    _states: list[bool] = field(default_factory=list)  # True = bad, per seq

    @property
    def expected_rate(self) -> float:  # type: ignore[override]
        total = self.p_gb + self.p_bg
        bad = self.p_gb / total if total > 0 else 0.0
        return (1 - bad) * self.loss_good + bad * self.loss_bad

    def _state(self, seq: int) -> bool:
        while len(self._states) <= seq:
            n = len(self._states)
            previous = self._states[-1] if self._states else False
            u = self.draws[2 * n]
            self._states.append((u >= self.p_bg) if previous else (u < self.p_gb))
        return self._states[seq]

    def lost(self, seq: int) -> bool:
        p = self.loss_bad if self._state(seq) else self.loss_good
        return self.draws[2 * seq + 1] < p


# -- one link ---------------------------------------------------------------------------------
LAG_PRUNE_STEPS = 512  # LinkModel._lags: the least size at which it forgets the steps before a message's
LAG_KEEP_STEPS = 100_000  # ... and the most it keeps


class _Lags(dict):
    """A receive-convention link's T_ij(t_k) of the steps it has looked at: step -> (whole steps,
    seconds); at more than ``limit`` of them it forgets those before the message in hand."""

    limit = LAG_PRUNE_STEPS


@dataclass(frozen=True)
class Window:
    start_s: float
    end_s: float

    def covers(self, time_s: float) -> bool:
        return self.start_s <= time_s < self.end_s


@dataclass
class LinkModel:
    sender: int
    receiver: int
    delay: DelayModel
    loss: LossModel
    duplicate_p: float = 0.0
    reorder_p: float = 0.0
    reorder_extra_s: float = 0.0
    delay_scale: float = 1.0
    partitions: list[Window] = field(default_factory=list)
    reference: str = "receive"  # whose time T_ij is a function of: "receive" (the paper's) or "send"
    duplicate_draws: DrawStream | None = None
    reorder_draws: DrawStream | None = None
    duplicate_delay_draws: DrawStream | None = None
    # "receive": T_ij(t_k) is a function of the step alone, and each message's search looks at the
    # steps around its delivery, mostly the same ones as the message before: each is computed once.
    _lags: dict[float, _Lags] = field(default_factory=dict, init=False, repr=False, compare=False)  # by dt_s

    @property
    def is_ideal(self) -> bool:
        no_delay = isinstance(self.delay, NoDelay) or (isinstance(self.delay, ConstantDelay) and self.delay.value_s == 0.0)
        return ((no_delay or self.delay_scale == 0.0) and isinstance(self.loss, NoLoss)
                and self.duplicate_p == 0.0
                and self.reorder_p == 0.0 and not self.partitions)

    def _extra_s(self, seq: int) -> float:
        return self.reorder_extra_s if self.reorder_p > 0 and self.reorder_draws[seq] < self.reorder_p else 0.0

    def imposed_delay_s(self, time_s: float, seq: int) -> float:
        """The delay of the message ``seq`` sent at ``time_s``, under the "send" convention."""
        return self.delay_scale * self.delay.delay_s(time_s, seq) + self._extra_s(seq)

    def delivery(self, send_step: int, seq: int, dt_s: float) -> tuple[int, float]:
        """(delivery step, delay in force then) of message ``seq`` sent at step ``send_step``."""
        if self.reference == "send":
            imposed = self.imposed_delay_s(send_step * dt_s, seq)
            return delivery_step(send_step, imposed, dt_s), imposed
        extra = self._extra_s(seq)
        lags = self._lags.get(dt_s)
        if lags is None:
            lags = self._lags[dt_s] = _Lags()
        elif len(lags) > lags.limit:  # the steps before the send step are not looked at again: forget them
            for key in [key for key in lags if key < send_step]:
                del lags[key]
            if len(lags) > LAG_KEEP_STEPS:  # messages far out of order: start again
                lags.clear()
            lags.limit = min(max(LAG_PRUNE_STEPS, 2 * len(lags)), LAG_KEEP_STEPS)  # a scan per as many new steps
        shared = extra == 0.0 and math.copysign(1.0, extra) > 0.0  # a reordered message's sum is its own (-0.0 too)
        budget = LAG_PRUNE_STEPS  # steps this message adds at most (a search of a million steps keeps few)

        def lag(k: int) -> tuple[int, float]:  # T_ij(t_k) in whole steps (rounded up), and in seconds
            nonlocal budget
            if shared:
                known = lags.get(k)
                if known is not None:
                    return known
            delay = self.delay_scale * self.delay.delay_s(k * dt_s, k) + extra
            found = delivery_step(0, delay, dt_s), delay
            if shared and budget:
                lags[k] = found
                budget -= 1
            return found

        k = send_step + lag(send_step)[0]  # a first guess: the delay at the send time
        steps, delay = lag(k)
        if k - steps >= send_step:  # visible at k: go back to the first step it is (t_k - T(t_k) >= t)
            while k > send_step:
                earlier, earlier_delay = lag(k - 1)
                if k - 1 - earlier < send_step:
                    break
                k, delay = k - 1, earlier_delay
            return k, delay
        for _ in range(MAX_RECEIVE_SEARCH_STEPS):  # not yet: forward until t_k - T(t_k) reaches t
            k += 1
            steps, delay = lag(k)
            if k - steps >= send_step:
                return k, delay
        return NEVER, delay

    def partitioned(self, time_s: float) -> bool:
        return any(w.covers(time_s) for w in self.partitions)


NEVER = 2**62  # the delivery step of a message whose delay outgrows time itself (dT/dt >= 1 throughout)
MAX_RECEIVE_SEARCH_STEPS = 1_000_000


def delivery_step(send_step: int, delay_s: float, dt_s: float) -> int:
    """The first step k with t_k >= t_send + T, for t_send = send_step * dt (integer arithmetic
    on the step count, so no float drift: a zero delay is delivered at the send step)."""
    return send_step + max(0, math.ceil(delay_s / dt_s - 1e-9))


@dataclass
class Delivery:
    step: int  # delivery step
    seq: int
    send_step: int
    imposed_delay_s: float
    value: tuple
    duplicate: bool

    def __lt__(self, other: Delivery) -> bool:
        return (self.step, self.seq, self.duplicate) < (other.step, other.seq, other.duplicate)


class LinkReceiver:
    """The receiving end of one link: applies the model, holds pending messages, and tracks the
    value in use, with everything it measures."""

    def __init__(self, model: LinkModel, dt_s: float, initial_value: tuple = (0.0, 0.0, 0.0)) -> None:
        self.model = model
        self.dt_s = dt_s
        self.ideal = model.is_ideal
        self.pending: list[tuple[int, int, bool, Delivery]] = []  # a heap, by (delivery step, seq, duplicate)
        self.value = initial_value  # the newest delivered s_j by send time, or the initial value
        self.value_send_step = -1
        self.delivered_seqs = bytearray()  # bit seq set once delivered (1 bit a step, not a set entry)
        self.delivered_far: set[int] = set()  # sequences beyond the bitmap's reach (a foreign agent's own numbering)
        # Per physical reception (one per message sent on the link), packed (8 bytes a value):
        self.received_send_steps = array("q")
        self.received_imposed_s = array("d")
        self.received_transport_s = array("d")
        self.received_fate = array("b")  # 0 delivered (possibly later), 1 lost, 2 delivered and duplicated
        # Per delivery:
        self.delivered_send_steps = array("q")
        self.delivered_steps = array("q")
        self.duplicates_discarded = 0
        self.out_of_order = 0
        # The records above start at these indices of the link's whole series: what the plant has
        # written to results.h5 is dropped (``acknowledge``), so the agent's memory stays flat.
        self.received_from = 0
        self.delivered_from = 0

    def receive(self, seq: int, send_step: int, time_s: float, value: tuple, transport_latency_s: float) -> None:
        m = self.model
        self.received_send_steps.append(send_step)
        self.received_transport_s.append(transport_latency_s)
        if self.ideal:
            self.received_imposed_s.append(0.0)
            self.received_fate.append(0)
            heapq.heappush(self.pending, (send_step, seq, False, Delivery(send_step, seq, send_step, 0.0, value, False)))
            return
        step, imposed = m.delivery(send_step, seq, self.dt_s)
        self.received_imposed_s.append(imposed)
        if step == NEVER or m.loss.lost(seq) or (m.partitions and (m.partitioned(time_s)
                                                                 or m.partitioned(step * self.dt_s))):
            self.received_fate.append(1)
            return
        heapq.heappush(self.pending, (step, seq, False, Delivery(step, seq, send_step, imposed, value, False)))
        if m.duplicate_p > 0 and m.duplicate_draws[seq] < m.duplicate_p:
            extra_steps = 1 + int(m.duplicate_delay_draws[seq] * 3)  # the copy trails by 1-3 steps
            copy = Delivery(step + extra_steps, seq, send_step, imposed, value, True)
            heapq.heappush(self.pending, (copy.step, seq, True, copy))
            self.received_fate.append(2)
        else:
            self.received_fate.append(0)

    BITMAP_MAX_SEQ = 8 * 2**20 * 8  # a bitmap of at most 8 MiB (67 M steps); beyond it, a set

    def _seen(self, seq: int) -> bool:
        """Whether seq was delivered before; marks it delivered."""
        if seq >= self.BITMAP_MAX_SEQ:
            if seq in self.delivered_far:
                return True
            self.delivered_far.add(seq)
            return False
        byte, bit = seq >> 3, 1 << (seq & 7)
        seen = self.delivered_seqs
        if byte >= len(seen):
            seen.extend(bytes(byte + 1 - len(seen) + 1024))
        elif seen[byte] & bit:
            return True
        seen[byte] |= bit
        return False

    def advance_to(self, step: int) -> tuple:
        """Deliver everything due by ``step``; returns the value to use at that step."""
        pending = self.pending
        while pending and pending[0][0] <= step:
            d = heapq.heappop(pending)[3]
            if self._seen(d.seq):
                self.duplicates_discarded += 1
                continue
            self.delivered_send_steps.append(d.send_step)
            self.delivered_steps.append(step)
            if d.send_step > self.value_send_step:
                self.value, self.value_send_step = d.value, d.send_step
            else:
                self.out_of_order += 1
        return self.value

    def report(self) -> dict:
        """What the link measured, as numpy arrays (for analysis and tests)."""
        import numpy as np

        return {k: (np.asarray(v) if isinstance(v, array) else v) for k, v in self.packed_report().items()}

    def acknowledge(self, received: int, delivered: int) -> None:
        """The plant holds the first ``received`` receptions and ``delivered`` deliveries of the
        link's series: forget them (counts beyond what is held, or before what was forgotten, are
        ignored)."""
        drop = min(max(0, received - self.received_from), len(self.received_fate))
        if drop:
            for series in (self.received_send_steps, self.received_imposed_s, self.received_transport_s,
                           self.received_fate):
                del series[:drop]
            self.received_from += drop
        drop = min(max(0, delivered - self.delivered_from), len(self.delivered_steps))
        if drop:
            del self.delivered_send_steps[:drop], self.delivered_steps[:drop]
            self.delivered_from += drop

    def packed_report(self) -> dict:
        """What the link measured and the plant does not hold yet, as packed ``array.array`` (what an
        agent sends; no numpy needed), with the index of its first reception and delivery. Taken
        whole while the link may be receiving on another thread: each series is cut at the length
        of the one appended last."""
        received = len(self.received_fate)  # appended after the other three (receive)
        delivered = len(self.delivered_steps)  # appended after delivered_send_steps (advance_to)
        return {
            "sender": self.model.sender,
            "receiver": self.model.receiver,
            "received_from": self.received_from,
            "delivered_from": self.delivered_from,
            "received_send_step": self.received_send_steps[:received],
            "imposed_delay_s": self.received_imposed_s[:received],
            "transport_latency_s": self.received_transport_s[:received],
            "fate": self.received_fate[:received],
            "delivered_send_step": self.delivered_send_steps[:delivered],
            "delivered_step": self.delivered_steps[:delivered],
            "duplicates_discarded": self.duplicates_discarded,
            "out_of_order": self.out_of_order,
        }



# -- building a link from the scenario's [network] table (plain dicts, as in the resolved TOML) ---
def link_spec(network: dict, sender: int, receiver: int) -> dict:
    """The model of link sender -> receiver: network.default with the keys of every matching
    [[network.link]] override replaced."""
    spec = dict(network.get("default", {}))
    for override in network.get("link", []):
        if (override["from"], override["to"]) == (sender, receiver):
            spec.update({k: v for k, v in override.items() if k not in ("from", "to") and v is not None})
    return spec


def delay_floor_s(spec: dict) -> float:
    """A lower bound, in seconds, of every delay the model of ``spec`` (a [network] ``delay`` table)
    can draw over the whole run: 0 where the delay can come arbitrarily close to zero (no delay, a
    truncated normal, a log-normal) or where the kind is unknown here. Loss, duplication,
    reordering (which only adds delay) and partitions do not lower it."""
    kind = spec.get("kind", "none")
    if kind == "constant":
        return float(spec["value_s"])
    if kind == "sinusoid":  # c + A sin(.) >= c - |A|, the least of the paper's (51)
        return max(0.0, float(spec["c_s"]) - abs(float(spec["amplitude_s"])))
    if kind == "uniform":
        return float(spec["low_s"])
    if kind == "trace":  # linear interpolation, held or looped: never below the least sample
        return min((float(d) for d in spec.get("delays_s") or ()), default=0.0)
    return 0.0


def build_delay(spec: dict, draws: DrawStream | None) -> DelayModel:
    kind = spec["kind"]
    if kind == "none":
        return NoDelay()
    if kind == "constant":
        return ConstantDelay(float(spec["value_s"]))
    if kind == "sinusoid":
        return SinusoidDelay(float(spec["c_s"]), float(spec["amplitude_s"]), float(spec["omega_rad_s"]),
                             float(spec.get("phase_rad", 0.0)))
    if kind == "uniform":
        return JitterDelay("uniform", float(spec["low_s"]), float(spec["high_s"]), draws)
    if kind == "normal":
        return JitterDelay("normal", float(spec["mean_s"]), float(spec["std_s"]), draws)
    if kind == "lognormal":
        return JitterDelay("lognormal", float(spec["mu"]), float(spec["sigma"]), draws)
    if kind == "trace":
        import numpy as np

        return TraceDelay(np.array(spec["times_s"], dtype=float), np.array(spec["delays_s"], dtype=float),
                          spec.get("at_end", "hold"))
    raise ValueError(f"unknown delay kind {kind!r}")


def build_loss(spec: dict, draws: DrawStream | None) -> LossModel:
    kind = spec["kind"]
    if kind == "none":
        return NoLoss()
    if kind == "bernoulli":
        return BernoulliLoss(float(spec["p"]), draws)
    if kind == "gilbert_elliott":
        return GilbertElliottLoss(float(spec["p_good_to_bad"]), float(spec["p_bad_to_good"]),
                                  float(spec.get("loss_good", 0.0)), float(spec.get("loss_bad", 1.0)), draws)
    raise ValueError(f"unknown loss kind {kind!r}")


class _LazyDraws:
    """A DrawStream made on first use, so that a model that never draws never imports numpy."""

    def __init__(self, *key: int) -> None:
        self._key = key
        self._stream: DrawStream | None = None

    def __getitem__(self, index: int) -> float:
        if self._stream is None:
            self._stream = DrawStream(*self._key)
        return self._stream[index]


def build_link_model(network: dict, seed: int, sender: int, receiver: int) -> LinkModel:
    """The emulated link sender -> receiver, with its own seeded random streams."""
    spec = link_spec(network, sender, receiver)

    def stream(purpose: int) -> _LazyDraws:
        return _LazyDraws(seed, sender, receiver, purpose)

    windows = [
        Window(float(p["start_s"]), float(p["end_s"]))
        for p in network.get("partition", [])
        if sender in p.get("followers", []) or receiver in p.get("followers", []) or [sender, receiver] in p.get("links", [])
    ]
    return LinkModel(
        sender, receiver,
        delay=build_delay(spec.get("delay", {"kind": "none"}), stream(DELAY)),
        loss=build_loss(spec.get("loss", {"kind": "none"}), stream(LOSS)),
        duplicate_p=float(spec.get("duplicate_p", 0.0)), reorder_p=float(spec.get("reorder_p", 0.0)),
        reorder_extra_s=float(spec.get("reorder_extra_s", 0.05)),
        delay_scale=float(network.get("delay_scale", 1.0)), partitions=windows,
        reference=network.get("delay_reference", "receive"),
        duplicate_draws=stream(DUPLICATE), reorder_draws=stream(REORDER),
        duplicate_delay_draws=stream(DUPLICATE_DELAY),
    )
