"""The run key (bus.auth): what a MAC binds, and the errors of a bad key."""

import pytest

from bus.auth import ENV, MAC_BYTES, QUERY, REPLY, RunKey, RunKeyError
from bus.messages import protocol_attachment, protocol_mac, protocol_of


class Attachment:  # what Zenoh hands over: something with to_bytes()
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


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


def test_the_scenario_replys_attachment_carries_the_version_and_the_mac():
    mac = RunKey.generate().sign("sff/r/scenario", b"text")
    attachment = Attachment(protocol_attachment(mac=mac))
    assert protocol_of(attachment) == "1" and protocol_mac(attachment) == mac
    assert protocol_of(Attachment(protocol_attachment())) == "1" and protocol_mac(Attachment(b"sff-protocol=1")) is None
    assert protocol_mac(Attachment(b"sff-protocol=1;mac=zz")) is None
