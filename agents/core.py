"""One follower's side of the lockstep step, with no transport: what an agent computes.

The agent process (``agents.process``) moves messages in and out of one or more cores; the
in-process reference (``scenarios.launch.reference``) wires the same cores to the plant's core
directly. Step k as a core sees it:

1. ``sliding(k, t_k, x)``: s_i(k) (13) from the follower's state, to be sent to each neighbour;
2. ``deliver(j, ...)``: a neighbour's s_j as it came off the wire (validated by the process);
3. ``control(k, expected)``: every message of step k through its link's emulation, the
   neighbour policy for neighbours that do not take part in the step (drop: a_ij = 0; hold: the
   last s_j), and u_i(k) of (14)/(43). Who takes part is the plant's word (the step's
   membership), never this process's own view of its neighbours: so every agent of a step uses
   the same neighbours;
4. ``advance(k)``: the weight law (16) over the step, and the next step's preparation.

In a two-phase run (``RunSettings.phases``, ``agents.config.step_phases``) step k's law needs
only what its neighbours sent up to step k - 1 (every link delays s_j by at least a step), so
``control(k)`` takes every message held up to step k through its link - those of step k only
queue there, due at k + 1 at the earliest - and ``missing_before(k, ...)`` says whose s_j(k - 1)
has not come. (Held Slidings: s_j of up to H steps come in one Batch, up to H steps behind.)
"""

from __future__ import annotations

from sff.agents.config import FollowerConfig, RunSettings
from sff.agents.law import LawFailed
from sff.bus.network import LinkReceiver

MAX_STEPS_AHEAD = 10**6  # a lagging (thawed) agent keeps what its neighbours sent ahead of it
ZERO = (0.0, 0.0, 0.0)


def is_member(membership: bytes, index: int) -> bool:
    """Whether the follower at scenario position ``index`` takes part in a step; an empty
    membership means everyone does (bit n of byte n // 8)."""
    return not membership or bool(membership[index >> 3] >> (index & 7) & 1)


class AgentCore:
    def __init__(self, config: FollowerConfig, settings: RunSettings, bare: bool = False) -> None:
        self.id = config.id
        self.settings = settings
        self.bare = bare
        self.controller = config.controller()
        self.closed_loop = config.law != "none" and not bare
        self.hold_gone = settings.neighbours_policy == "hold"
        self.neighbour_ids = [j for j, _ in config.neighbours]
        index = {fid: n for n, fid in enumerate(settings.follower_ids)}
        self._neighbour_index = [index[j] for j in self.neighbour_ids]
        self.links = {j: LinkReceiver(config.links[j], settings.dt_s) for j in self.neighbour_ids}
        self._receivers = [self.links[j] for j in self.neighbour_ids]
        self.buffers: dict[int, dict[int, tuple]] = {j: {} for j in self.neighbour_ids}
        self._buffers = [self.buffers[j] for j in self.neighbour_ids]
        self.last_sequence: dict[int, int] = {}
        self._a = tuple(a for _, a in config.neighbours)  # a_ij, in neighbour order
        self._weights = list(self._a)
        self.realtime = settings.realtime
        self.two_phase = settings.phases == 2
        # How far behind this agent's step a neighbour's s_j may be: one step (it is at most one step
        # ahead of us), or a held Batch's H steps (``RunSettings.sliding_hold_steps``).
        self._behind = settings.sliding_hold_steps if self.two_phase else 1
        self._newest = [-1] * len(self.neighbour_ids)  # per neighbour, the newest step of an s_j that came
        self._position = {j: n for n, j in enumerate(self.neighbour_ids)}
        self.sliding_m = ZERO
        self.messages_sent = 0
        self.filter = None  # the navigation filter (navigation.filter = "ekf"): the law flies its estimate
        if config.navigation_filter is not None and not bare:
            from sff.agents.navigation_filter import RelativeEkf  # numpy: only for a follower with a filter

            self.filter = RelativeEkf(config.navigation_filter)

    # -- receiving --------------------------------------------------------------------------
    def rejects(self, sender: int, step: int, sequence: int, current_step: int | None) -> str | None:
        """Why a sliding message from ``sender`` cannot be used, or None if it can."""
        if sender not in self.buffers:
            return f"sender {sender} is not a neighbour of {self.id}"
        if sequence <= self.last_sequence.get(sender, -1):
            return f"sequence {sequence} from {sender} already seen"
        # Neighbours are at most one step ahead, unless this agent lags (it was frozen); their s_j come
        # at most a step late, or a held Batch's steps late; in real time a message may come any
        # number of steps late (its link delivers it at once).
        oldest = 0 if self.realtime else current_step - self._behind if current_step is not None else 0
        if current_step is not None and not oldest <= step <= current_step + MAX_STEPS_AHEAD:
            return f"step {step} implausible at step {current_step}"
        return None

    def deliver(self, sender: int, step: int, sequence: int, time_s: float, value: tuple, latency_s: float) -> None:
        self.last_sequence[sender] = sequence
        self.buffers[sender][step] = (sequence, time_s, value, latency_s)
        n = self._position[sender]
        if step > self._newest[n]:
            self._newest[n] = step

    def expected(self, membership: bytes) -> list[int]:
        """Positions (in neighbour order) of the neighbours taking part in the step."""
        return [n for n, index in enumerate(self._neighbour_index) if is_member(membership, index)]

    def missing(self, step: int, expected: list[int]) -> list[int]:
        """The neighbours taking part in the step whose s_j(step) has not arrived (none in real
        time: the law acts on what has arrived)."""
        if self.realtime:
            return []
        ids, buffers = self.neighbour_ids, self._buffers
        return [ids[n] for n in expected if step not in buffers[n]]

    def missing_before(self, step: int, previous: list[int], expected: list[int]) -> list[int]:
        """Two phases: the neighbours taking part in step - 1 (``previous``, as this agent last
        knew it) and in this step whose s_j(step - 1) has not come - nor a later one: a neighbour
        that has sent one of this step or after will not send that of step - 1 any more (it was
        out of step - 1 as the plant saw it)."""
        ids, newest, before = self.neighbour_ids, self._newest, step - 1
        return [ids[n] for n in expected if n in previous and newest[n] < before]

    # -- the step ---------------------------------------------------------------------------
    def sliding(self, step: int, time_s: float, state) -> tuple[float, float, float]:
        """Step 1: s_i(k) (13) from the state [q_i, q_i'] at t_k as measured, or as the navigation filter
        estimates it from the measurement (zero in bare mode)."""
        if self.bare:
            self.sliding_m = ZERO
            return ZERO
        if self.filter is not None:  # the law flies the filter's estimate from the measured state
            state = self.filter.estimate(step, state)
        try:
            self.sliding_m = self.controller.sliding(time_s, state)
        except Exception as error:  # the law's own (a user's law): the run stops, naming it
            raise self._failed(step, "sliding", error) from error
        return self.sliding_m

    def control(self, step: int, expected: list[int]) -> tuple[float, float, float]:
        """Step 3: each neighbour's message of this step through its link, then u_i(k)."""
        values, weights, a = [], self._weights, self._a
        hold = self.hold_gone
        through = self.realtime or self.two_phase
        for n, (link, buffer) in enumerate(zip(self._receivers, self._buffers)):
            # Everything sent up to this step, in order: in real time however late it came; in two
            # phases the s_j(k - 1) awaited and, if it has come already, s_j(k) (due at k + 1 at the
            # earliest: its link only queues it, as three phases would at step k).
            if through and buffer:
                for sent in sorted(k for k in buffer if k <= step):
                    sequence, time_s, value, latency_s = buffer.pop(sent)
                    link.receive(sequence, sent, time_s, value, latency_s)
            received = buffer.pop(step, None)
            if received is not None:
                sequence, time_s, value, latency_s = received
                link.receive(sequence, step, time_s, value, latency_s)
            values.append(link.advance_to(step))
            weights[n] = a[n] if hold or n in expected else 0.0  # degraded: drop a neighbour that is out
            if buffer and min(buffer) < step:
                for stale in [k for k in buffer if k < step]:
                    del buffer[stale]
        if not self.closed_loop:
            thrust = ZERO
        else:
            try:
                thrust = self.controller.finish(values, weights)
            except Exception as error:
                raise self._failed(step, "finish", error) from error
        if self.filter is not None:
            self.filter.command(thrust)  # what its prediction to step k + 1 holds over the step
        return thrust

    def estimate(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None:
        """The filter's estimate of the step in hand - q_i (m), q_i' (m/s) and its covariance's 21
        distinct entries, row by row (SI) - for the plant to record; None without a filter."""
        f = self.filter
        if f is None or f.x is None:
            return None
        return tuple(f.x[:3]), tuple(f.x[3:]), f.covariance_upper()

    def advance(self, step: int) -> tuple[float, ...] | None:
        """Step 4: (16) over the step and the next step's preparation; returns W_i when a
        checkpoint is due after this step."""
        if self.bare:
            return None
        dt = self.settings.dt_s
        try:
            self.controller.advance(dt, (step + 1) * dt, adapt=self.closed_loop)
            if step % self.settings.checkpoint_every_steps == 0:
                return tuple(self.controller.checkpoint()) or None  # a law with nothing to keep sends nothing
        except Exception as error:
            raise self._failed(step, "advance", error) from error
        return None

    def _failed(self, step: int, where: str, error: Exception) -> LawFailed:
        return LawFailed(self.id, step, type(self.controller).__name__, where, error)
