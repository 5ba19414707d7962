"""The run key (bus.auth): what a MAC binds, and the errors of a bad key."""

import pytest

from sff.bus.auth import ENV, MAC_BYTES, NONCE_BYTES, QUERY, REPLY, RunKey, RunKeyError, new_nonce
from sff.bus.messages import hex_field, protocol_attachment, protocol_fields


class Attachment:  # what Zenoh hands over: something with to_bytes() and a length
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data

    def __len__(self) -> int:
        return len(self.data)


def test_a_mac_binds_the_key_the_payload_the_domain_and_the_secret():
    key = RunKey.generate()
    mac = key.sign("sff/r/control/1", b"payload")
    assert len(mac) == MAC_BYTES and key.check("sff/r/control/1", b"payload", mac)
    assert not key.check("sff/r/control/2", b"payload", mac)  # another follower's key
    assert not key.check("sff/r/control/1", b"payloaD", mac)  # another payload
    assert not key.check("sff/r/control/1", b"payload", mac, QUERY)  # a message's MAC is no query's
    assert not key.check("sff/r/control/1", b"payload", key.sign("sff/r/control/1", b"payload", REPLY))
    assert not RunKey.generate().check("sff/r/control/1", b"payload", mac)  # another run's key
    assert not key.check("sff/r/control/1", b"payload", None)
    assert not key.check("sff/r/control/1", b"payload", mac[:-1])


def test_without_a_key_nothing_is_signed_and_everything_passes():
    none = RunKey(None)
    assert not none.enabled and none.sign("k", b"p") is None and none.check("k", b"p", None)
    assert none.environment() == {}


def test_a_key_travels_through_the_environment_and_a_file(tmp_path, monkeypatch):
    key = RunKey.generate()
    monkeypatch.setenv(ENV, key.environment()[ENV])
    assert RunKey.from_environment().check("k", b"p", key.sign("k", b"p"))
    path = tmp_path / "run.key"
    key.write(path)
    assert path.stat().st_mode & 0o777 == 0o600
    assert RunKey.from_environment(path).check("k", b"p", key.sign("k", b"p"))  # the file wins over the variable
    with pytest.raises(FileExistsError):
        key.write(path)  # never overwritten


@pytest.mark.parametrize("text, says", [("not hex", "not a run key"), ("abcd", "at least 16 bytes")])
def test_a_bad_key_names_where_it_came_from(tmp_path, text, says):
    path = tmp_path / "run.key"
    path.write_text(text)
    with pytest.raises(RunKeyError, match=f"--run-key-file {path}: .*{says}"):
        RunKey.from_file(path)
    with pytest.raises(RunKeyError, match="--run-key-file .*missing.key: No such file"):
        RunKey.from_file(tmp_path / "missing.key")


def test_a_mac_binds_the_run_instance_so_another_runs_messages_fail():
    """Issue 16: a signed Stop recorded from an earlier run with the same id and key file stopped a later run."""
    key = RunKey.generate()
    earlier, later = key.bound(new_nonce()), key.bound(new_nonce())
    stop = earlier.sign("sff/demo/stop", b"stop")
    assert earlier.check("sff/demo/stop", b"stop", stop)
    assert not later.check("sff/demo/stop", b"stop", stop)
    assert later.bound(earlier.nonce).check("sff/demo/stop", b"stop", stop)
    with pytest.raises(RunKeyError, match="nonce has 16 bytes"):
        key.bound(b"short")


class Query:  # what a queryable is handed: a key, a payload and an attachment
    def __init__(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        self.key_expr, self.payload = key, Attachment(payload)
        self.attachment = None if attachment is None else Attachment(attachment)


class Sample:
    def __init__(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        self.key_expr, self.payload = key, Attachment(payload)
        self.attachment = None if attachment is None else Attachment(attachment)


def test_a_reply_binds_the_querys_challenge_so_a_recorded_reply_answers_no_later_query():
    key = RunKey.generate().bound(new_nonce())
    challenge, attachment = key.query_attachment("sff/r/report/2", b"ping")
    assert len(challenge) == 16 and len(attachment) == 32
    assert key.allows(Query("sff/r/report/2", b"ping", attachment)) == challenge
    assert key.allows(Query("sff/r/report/2", b"pong", attachment)) is None  # the MAC covers the payload too
    assert key.allows(Query("sff/r/report/2", b"ping", None)) is None
    assert RunKey(None).allows(Query("k", b"", attachment)) == challenge  # no key: every query is answered
    replies = []

    class Replier(Query):
        def reply(self, key_expr, payload, attachment=None):
            replies.append(Sample(key_expr, payload, attachment))

    key.reply(Replier("sff/r/report/2", b"", None), "sff/r/report/2", b"pong", challenge)
    (answer,) = replies
    assert key.signed(answer, challenge)
    assert not key.signed(answer, new_nonce())  # the same answer to a later query


def test_the_scenario_replys_attachment_carries_the_version_the_nonce_and_the_mac():
    nonce, mac = new_nonce(), RunKey.generate().sign("sff/r/scenario", b"text")
    fields = protocol_fields(Attachment(protocol_attachment(nonce=nonce, mac=mac)))
    assert fields["version"] == "2" and hex_field(fields, "nonce", NONCE_BYTES) == nonce
    assert hex_field(fields, "mac", MAC_BYTES) == mac
    assert protocol_fields(Attachment(b"sff-protocol=1"))["version"] == "1"
    assert protocol_fields(None)["version"] == "none" and protocol_fields(Attachment(b"\xff"))["version"] == "unreadable"
    assert hex_field(protocol_fields(Attachment(b"sff-protocol=2;mac=zz")), "mac", MAC_BYTES) is None
    assert hex_field(protocol_fields(Attachment(b"sff-protocol=2;mac=abcd")), "mac", MAC_BYTES) is None


def test_a_weak_or_world_readable_key_file_is_warned_about(tmp_path, caplog):
    """Issue 17: an all-zero key in a world-readable file was accepted silently."""
    import logging
    import os

    weak = tmp_path / "zero.key"
    weak.write_text("00" * 32 + "\n")
    os.chmod(weak, 0o644)
    with caplog.at_level(logging.WARNING, logger="bus.auth"):
        RunKey.from_file(weak)
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "only 1 distinct byte values" in said and "readable by others (mode 644)" in said
    caplog.clear()
    good = tmp_path / "run.key"
    RunKey.generate().write(good)  # 0600, random
    with caplog.at_level(logging.WARNING, logger="bus.auth"):
        RunKey.from_file(good)
    assert not caplog.records
