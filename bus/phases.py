"""Two phases or three: how many the run's lockstep step has, decided from the resolved scenario
(plain data, as every process of the run has it), so that the plant and every agent decide alike
(docs/PROTOCOL.md, "The step cycle")."""

from __future__ import annotations

import math
from collections.abc import Iterator

from sff.bus.network import delay_floor_s, link_spec


def directed_links(graph: dict, ids: list[int]) -> Iterator[tuple[int, int]]:
    """Every link (sender j, receiver i) of the scenario's graph table: a_ij > 0 of ``adjacency``
    (a matrix in [[follower]] order), or both ways of each of ``edges`` ([i, j, a_ij] by id)."""
    if "edges" in graph:
        for i, j, _ in graph["edges"]:
            yield j, i
            yield i, j
        return
    for n, row in enumerate(graph["adjacency"]):
        for m, a in enumerate(row):
            if a > 0.0:
                yield ids[m], ids[n]


# What a receiver's transport latency of an s_j runs to (summary.json ``transport_latency_to``): its
# arrival (three phases: each s_j is taken on a callback as it comes), or when the agent took it (two
# phases: the s_j(k - 1) wait in Zenoh's channel for State(k), ``bus.inbox.Inbox.defer``).
ARRIVAL, TAKEN = "arrival", "taken"


def latency_to(phases: int) -> str:
    return TAKEN if phases == 2 else ARRIVAL


# Margin over the link model's rounding (bus.network.delivery_step: a delay above 1e-9 T is
# delivered at the next step at the earliest), so that no rounding of a floor can matter.
DELAY_FLOOR_MARGIN = 1e-6


def step_phases(data: dict) -> tuple[int, str]:
    """How many phases the run's step has, and why (docs/PROTOCOL.md, "The step cycle").

    Two - State -> Control, each agent sending its s_i(k) with its u_i(k) - when no follower's law
    can use a neighbour's s_j(k) at step k: every link's delay is bounded below for the whole run
    (``bus.network.delay_floor_s``), so that the receiver's s_j(t - T_ij(t)) of (43) is a message
    of an earlier step (the link model delivers the message of step k at step k + 1 at the
    earliest). Then at step k an agent needs only the s_j(k - 1) its neighbours sent with their
    controls of step k - 1, which are in before the plant puts State(k): one wake per step instead
    of two, and the same trajectories bit for bit. Three - State -> Sliding -> Control - otherwise:
    ``sim.phases = "three"``, a link whose delay can fall below that bound, real time (no barrier:
    nothing waits for a neighbour anyway) or scheduled faults (whose exact replay is that of the
    three-phase step)."""
    phases, reason, _ = _decided(data)
    return phases, reason


def step_s(sim: dict) -> float:
    """The agents' step: the control period, else the integration step."""
    return float(sim.get("control_period_s", sim["dt_s"]))


def _decided(data: dict) -> tuple[int, str, float | None]:
    """``step_phases``'s decision, and the least delay of any link where it rests on one."""
    sim = data["sim"]
    if sim.get("phases", "auto") == "three":
        return 3, 'sim.phases = "three"', None
    if sim.get("realtime", False):
        return 3, "real time (sim.realtime): no barrier, so no step waits for a neighbour", None
    if data.get("faults"):
        return 3, "the scenario schedules faults (their exact replay is the three-phase step's)", None
    period_s = step_s(sim)
    least = _least_delay(data)
    if least is None:
        return 2, "no follower has a neighbour: no step waits for an s_j", None
    floor_s, sender, receiver = least
    if floor_s < DELAY_FLOOR_MARGIN * period_s:
        return 3, (f"the delay of link {sender} -> {receiver} can be as short as {floor_s:g} s: its s_j(k) may be "
                   f"used at step k (the control period is {period_s:g} s)"), floor_s
    return 2, (f"every link's delay is at least {floor_s:g} s for the whole run (link {sender} -> {receiver} the "
               f"shortest; the control period is {period_s:g} s): no law uses a neighbour's s_j of the current step"), \
        floor_s


def _least_delay(data: dict) -> tuple[float, int, int] | None:
    """The least delay any graph link can impose over the run (``bus.network.delay_floor_s`` times
    ``network.delay_scale``), with that link (sender, receiver); None if the graph has no link."""
    network = data.get("network", {})
    scale = float(network.get("delay_scale", 1.0))
    ids = [int(f["id"]) for f in data["follower"]]
    least: tuple[float, int, int] | None = None
    for sender, receiver in directed_links(data["graph"], ids):
        floor_s = scale * delay_floor_s(link_spec(network, sender, receiver).get("delay", {}))
        if least is None or floor_s < least[0]:
            least = (floor_s, sender, receiver)
    return least


# The most steps of s_i an agent holds for one put (docs/PROTOCOL.md, "Held Slidings"): ten steps
# take nine puts in ten off the wire; more would save little and make each Batch longer.
MAX_HOLD_STEPS = 10


def sliding_hold_steps(data: dict) -> int:
    """In a two-phase run, for how many steps an sff agent of one follower may hold its s_i before
    it puts them in one Batch (docs/PROTOCOL.md, "Held Slidings"): H steps where every link delays
    every s_j by at least H control periods, so that s_j(k) is never used before step k + H and the
    Batch put after u_j(k) of its last step, k = mH - 1, comes before any step needs what it holds.
    1 (each s_i put in its step) in three phases, with ``bus.batch_sliding = false``, or where a
    link's least delay is under two periods."""
    phases, _, floor_s = _decided(data)
    if phases != 2 or floor_s is None or not data.get("bus", {}).get("batch_sliding", True):
        return 1
    # The link model delivers s_j(m) at step m + ceil(T / period - 1e-9) at the earliest
    # (bus.network.delivery_step); floor(x + 1e-6) never exceeds that for x = T / period.
    return max(1, min(MAX_HOLD_STEPS, math.floor(floor_s / step_s(data["sim"]) + 1e-6)))
