"""An agent process's start-up handshake with its plant, before it declares anything.

1. ``fetch_scenario``: ask the plant's ``scenario`` queryable (every queryable on the key, each
   answer read: two sessions answering as the plant are refused) for the resolved scenario and the
   run instance's nonce, to which every later MAC of the run is bound;
2. ``refuse_live_ids``: ask ``live`` whether one of our followers already flies (then leave the run
   alone);
3. ``restore_checkpoints``: a restarted follower asks for the plant's checkpoint of its W_i.

Each answer counts only from the plant's session and signed for our challenge (docs/PROTOCOL.md,
"Start-up"); the queries are the protocol table's (``bus.query``).
"""

from __future__ import annotations

import json
import logging
import time

import zenoh

from sff.agents.config import ConfigError, parse_scenario
from sff.agents.stepping import PLANT
from sff.bus.auth import NONCE_BYTES, REPLY, RunKey, new_nonce
from sff.bus.inbox import Rejections, Senders
from sff.bus.keys import Keys
from sff.bus.messages import (
    PROTOCOL_VERSION,
    SCENARIO_JSON,
    Checkpoint,
    MessageRejected,
    hex_field,
    protocol_attachment,
    protocol_fields,
)
from sff.bus.protocol import SCENARIO_QUERY_TIMEOUT_S
from sff.bus.query import QueryableWatch, first, query, replier_of
from sff.bus.session import file_endpoints

log = logging.getLogger(__name__)

REFUSAL_GRACE_S = 3.0  # an unsigned refusal of our protocol version is believed if no signed answer comes meanwhile


class Handshake:
    """The start-up queries of an agent process of ``follower_ids`` on ``session``."""

    def __init__(self, session: zenoh.Session, keys: Keys, run_key: RunKey, senders: Senders, rejections: Rejections,
                 follower_ids: list[int], startup_timeout_s: float, connect: list[str], zenoh_config, mode: str) -> None:
        self.session, self.keys, self.run_key = session, keys, run_key
        self.senders, self.rejections = senders, rejections
        self.ids = list(follower_ids)
        self.startup_timeout_s = startup_timeout_s
        self.connect, self.zenoh_config, self.mode = connect, zenoh_config, mode

    def refuse_live_ids(self) -> None:
        """A follower runs once per run: if the plant (its ``live`` queryable) already counts one of
        ours as live - answered from a session of its own - refuse (ConfigError) before declaring
        anything, leaving the run undisturbed. (A stranger's token does not count: the plant counts
        only followers that answered it.) A follower whose process was just killed stays live for
        up to degraded.reconnect_s, so it is rechecked for a few seconds."""
        session, deadline = self.session, time.monotonic() + 3.0
        while True:
            challenge, attachment = self.run_key.query_attachment(self.keys.live)

            def ours_live(reply, challenge=challenge) -> set[int] | None:
                if reply.ok is None or not self._from_plant(reply, challenge):
                    return None
                try:
                    return {int(i) for i in json.loads(reply.ok.payload.to_string())} & set(self.ids)
                except (ValueError, TypeError):
                    return None

            live = first(query(session, "live", self.keys.live, attachment), ours_live) or set()
            if not live or time.monotonic() >= deadline:
                break
            time.sleep(0.25)
        if live:
            taken = ", ".join(str(fid) for fid in sorted(live))
            raise ConfigError(f"follower {taken} is already live in run {self.keys.run_id} (the plant counts it as "
                              f"live); this process leaves the run alone")

    def restore_checkpoints(self, controllers: dict) -> dict[int, int]:
        """A restarted follower takes its network weights W_i from the plant's checkpoint (its
        controller's ``restore``); returns follower -> the step of the checkpoint restored."""
        session, restored = self.session, {}
        handlers = {}
        for fid in self.ids:
            key = self.keys.checkpoint(fid)
            challenge, attachment = self.run_key.query_attachment(key)
            handlers[fid] = (challenge, query(session, "restore", key, attachment))
        for fid, (challenge, handler) in handlers.items():
            def checkpoint_of(reply, fid=fid, challenge=challenge) -> Checkpoint | None:
                if reply.ok is None or not self._from_plant(reply, challenge):
                    return None
                try:
                    checkpoint = Checkpoint.decode(reply.ok.payload.to_bytes())
                except MessageRejected as error:
                    self.rejections.add(error, self.keys.checkpoint(fid))
                    return None
                return checkpoint if checkpoint.sender == fid else None

            checkpoint = first(handler, checkpoint_of)
            if checkpoint is not None and controllers[fid].restore(checkpoint.weights):
                log.info("follower %d: restored W from the checkpoint of step %d", fid, checkpoint.step)
                restored[fid] = checkpoint.step
        return restored

    def _from_plant(self, reply, challenge: bytes) -> bool:
        """Whether a reply comes from the run's plant (the session that sent the scenario) and is
        signed for our challenge."""
        return replier_of(reply) == self.senders.known.get(PLANT) and self.run_key.signed(reply.ok, challenge)

    def fetch_scenario(self) -> dict:
        """Ask the plant's queryable for the run's scenario, retrying until the startup timeout.
        Each query carries a fresh challenge; a reply counts only if it is signed for it (in a keyed
        run) - checked before anything else of the reply is read. The reply names the run instance
        (its nonce), to which every later MAC of the run is bound."""
        deadline = time.monotonic() + self.startup_timeout_s
        keyed = self.run_key.enabled
        plant = QueryableWatch(self.session, self.keys.scenario)  # the plant may start after us: sff run starts both at once
        try:
            return self._ask_for_scenario(plant, deadline, keyed)
        finally:
            plant.close()

    def _ask_for_scenario(self, plant: QueryableWatch, deadline: float, keyed: bool) -> dict:
        session = self.session
        unsigned: set[str] = set()  # sessions that answered without a valid MAC
        refusal, refused_at, versions = None, None, set()
        mismatch_at = None  # when a reply signed with another key came (a stranger's, or the plant's with another key)
        while time.monotonic() < deadline:
            # Ask once a queryable is in reach (at most a query's timeout later: ask anyway).
            plant.wait(min(SCENARIO_QUERY_TIMEOUT_S, deadline - time.monotonic()))
            answers = {}  # replier session -> (nonce, scenario text); every reply, not Zenoh's consolidated one
            challenge = new_nonce()
            attachment = protocol_attachment(challenge=challenge, format=SCENARIO_JSON)  # JSON: 20x faster to read
            # Every reply is read (not the first valid one): two sessions answering as the plant are refused.
            for reply in query(session, "scenario", self.keys.scenario, attachment):
                if reply.ok is None:
                    text = reply.err.payload.to_string() if reply.err is not None else ""
                    if text.startswith("this plant speaks sff protocol") and refusal is None:
                        refusal, refused_at = text, time.monotonic()  # unsigned: believed only if nothing better comes
                    continue
                replier = str(reply.replier_id.zid)
                fields = protocol_fields(reply.ok.attachment)
                nonce = hex_field(fields, "nonce", NONCE_BYTES)
                text = reply.ok.payload.to_bytes()
                mac = hex_field(fields, "mac", 16)
                if keyed:
                    if nonce is None or not self.run_key.bound(nonce).check(self.keys.scenario, text, mac, REPLY,
                                                                            challenge):
                        unsigned.add(replier)
                        if mac is not None and mismatch_at is None:
                            mismatch_at = time.monotonic()
                        continue  # not this run's plant (or a plant without the run key): nothing else of it is read
                elif mac is not None:
                    raise ConfigError("the plant signs this run's messages with a run key and this agent has none: "
                                      "give it the plant's --run-key-file")
                if fields["version"] != str(PROTOCOL_VERSION):
                    if keyed:  # signed by this run's plant: it speaks another version
                        raise ConfigError(f"the plant speaks sff protocol {fields['version']}, this agent sff protocol "
                                          f"{PROTOCOL_VERSION}: use an sff of the plant's version")
                    versions.add(fields["version"])
                    continue
                if nonce is None:
                    unsigned.add(replier)
                    continue
                answers[replier] = (nonce, text.decode(errors="replace"))
            if len(answers) > 1:
                raise ConfigError(f"{len(answers)} sessions answer as the plant of this run ("
                                  f"{', '.join(sorted(z[:8] + '..' for z in answers))}): two plants share the run id, "
                                  f"or one is an impostor; this agent joins neither")
            if answers:
                (zid, (nonce, text)), = answers.items()
                self.senders.learn(PLANT, zid)
                self.run_key = self.run_key.bound(nonce)
                return parse_scenario(text)
            if refusal is not None and time.monotonic() - refused_at >= REFUSAL_GRACE_S:
                raise ConfigError(f"{refusal} (this agent speaks sff protocol {PROTOCOL_VERSION})")
            if mismatch_at is not None and time.monotonic() - mismatch_at >= REFUSAL_GRACE_S:
                raise ConfigError(f"the plant answering on {self.keys.scenario} signs with another run key than this "
                                  "agent's (--run-key-file, or SFF_RUN_KEY): give the plant and every agent the same key")
        connected = list(session.info.routers_zid()) + list(session.info.peers_zid())
        endpoints = self.connect + [e for e in file_endpoints(self.zenoh_config, "connect", self.mode)
                                    if e not in self.connect]
        if unsigned:
            raise ConfigError(f"{len(unsigned)} session(s) answered on {self.keys.scenario} without this run's key "
                              f"({', '.join(sorted(z[:8] + '..' for z in unsigned))}): give the plant and this agent "
                              "the same --run-key-file, or neither")
        if versions:
            raise ConfigError(f"the plant speaks sff protocol {', '.join(sorted(versions))}, this agent sff protocol "
                              f"{PROTOCOL_VERSION}: use an sff of the plant's version")
        why = ("is the run id right and its plant running?" if connected else
               "this session reached no other (is the endpoint right and reachable, and - with TLS or "
               "passwords - were its certificate and password accepted? the other side's log says)")
        raise ConfigError(f"no plant answered on {self.keys.scenario} within {self.startup_timeout_s:g} s "
                          f"(connect {endpoints}): {why}")

