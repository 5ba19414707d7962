"""`sff certs`: the authority, the certificates, the configs Zenoh reads, and bad arguments."""

from __future__ import annotations

import ipaddress
import json
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from bus.auth import RunKey
from bus.session import session_config
from scenarios.ops.certs import CertsError, access_control, make_deployment
from tests.helpers import sff


def _json(path):
    return json.loads("".join(line for line in path.read_text().splitlines(True) if not line.startswith("//")))


def test_a_deployment_has_a_verifiable_certificate_per_role_and_configs_zenoh_accepts(tmp_path):
    written = make_deployment(tmp_path / "d", [1, 2, 3], "tls/10.0.0.5:7447", "tls/ground.example:7448")
    d = tmp_path / "d"
    assert [p.name for p in written] == ["plant.json5", "router.json5", "observer.json5", "agent-1.json5",
                                         "agent-2.json5", "agent-3.json5"]
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    for role in ("plant", "router", "observer", "follower-1", "follower-2", "follower-3"):
        cert = x509.load_pem_x509_certificate((d / f"{role}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        assert stat.S_IMODE((d / f"{role}.key").stat().st_mode) == 0o600
    plant_names = x509.load_pem_x509_certificate((d / "plant.pem").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert ipaddress.ip_address("10.0.0.5") in plant_names.get_values_for_type(x509.IPAddress)
    router_names = x509.load_pem_x509_certificate((d / "router.pem").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert router_names.get_values_for_type(x509.DNSName) == ["ground.example"]
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600  # a password inside
    assert stat.S_IMODE((d / "run.key").stat().st_mode) == 0o600 and RunKey.from_file(d / "run.key").enabled
    # sff's own merge accepts each config for its role (the agents' mode is theirs: client).
    session_config(zenoh_config=d / "plant.json5")
    session_config(mode="router", zenoh_config=d / "router.json5")
    agent = session_config(mode="client", zenoh_config=d / "agent-2.json5")
    assert json.loads(agent.get_json("connect/endpoints")) == ["tls/ground.example:7448"]  # via the router
    users = dict(line.split(":", 1) for line in (d / "users.txt").read_text().split())
    assert _json(d / "agent-2.json5")["transport"]["auth"]["usrpwd"] == {"user": "follower-2",
                                                                        "password": users["follower-2"]}
    assert len(set(users.values())) == 6


def test_without_a_router_endpoint_the_agents_connect_to_the_plant(tmp_path):
    make_deployment(tmp_path, [4], "tls/plant.lab:9000")
    assert _json(tmp_path / "agent-4.json5")["connect"]["endpoints"] == ["tls/plant.lab:9000"]
    assert _json(tmp_path / "router.json5")["connect"]["endpoints"] == ["tls/plant.lab:9000"]


def test_the_policy_lets_a_follower_publish_only_its_own_keys():
    acl = access_control([1, 2])
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    writes = {p["subjects"][0]: p["rules"] for p in acl["policies"] if p["id"].startswith("follower-")}
    assert writes == {"follower-1": ["follower-1-writes", "follower-1-asks"],
                      "follower-2": ["follower-2-writes", "follower-2-asks"]}
    assert rules["follower-1-asks"]["key_exprs"] == ["sff/*/checkpoint/1"]  # its own checkpoint, no other
    assert all(key.endswith(("/1", "/agent/1")) for key in rules["follower-1-writes"]["key_exprs"])
    assert rules["follower-1-writes"]["flows"] == ["ingress"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["follower-2"] == {"id": "follower-2", "cert_common_names": ["follower-2"],
                                      "usernames": ["follower-2"]}
    reads_only = [p["rules"] for p in acl["policies"] if "observer" in p["subjects"]]
    assert reads_only == [["read", "ask", "forward", "deliver"]]  # the observer may subscribe and ask, not publish


@pytest.mark.parametrize("args, says", [
    (["--plant-endpoint", "tcp/10.0.0.1:7447"], "a secured endpoint is tls/HOST:PORT"),
    (["--plant-endpoint", "tls/10.0.0.1"], "expected tls/HOST:PORT"),
    (["--plant-endpoint", "tls/0.0.0.0:7447"], "not a wildcard"),
    (["--router-endpoint", "tls/r:99999"], "--router-endpoint"),
    (["--scenario", "no-such-scenario"], "no-such-scenario"),
])
def test_bad_arguments_exit_2_naming_what_was_wrong(tmp_path, args, says):
    result = sff("certs", str(tmp_path / "d"), *args)
    assert result.returncode == 2 and says in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "d" / "ca.key").exists()


def test_a_directory_that_is_not_empty_is_left_alone(tmp_path):
    (tmp_path / "ca.key").write_text("an older authority")
    with pytest.raises(CertsError, match="not empty"):
        make_deployment(tmp_path, [1])
    assert (tmp_path / "ca.key").read_text() == "an older authority"
