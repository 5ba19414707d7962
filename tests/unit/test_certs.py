"""`sff certs`: the authority, the certificates, the configs Zenoh reads, and bad arguments."""

from __future__ import annotations

import ipaddress
import json
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from sff.bus.auth import RunKey
from sff.bus.protocol import ROWS, Role, Transport, key_pattern
from sff.bus.session import session_config
from sff.scenarios.cli import main
from sff.scenarios.launch.launcher import agent_groups
from sff.scenarios.ops.certs import ACTIONS, CertsError, access_control, agent_roles, make_deployment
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
    acl = access_control(agent_roles([1, 2]))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    writes = {p["subjects"][0]: p["rules"] for p in acl["policies"] if p["id"].startswith("follower-")}
    assert writes == {f"follower-{i}": [f"follower-{i}-{a}" for a in ("puts", "answers", "asks", "tokens")]
                      for i in (1, 2)}
    assert [k for k in rules["follower-1-asks"]["key_exprs"] if "checkpoint" in k] == ["sff/*/checkpoint/1"]
    assert all(key.endswith(("/1", "/agent/1")) for key in rules["follower-1-puts"]["key_exprs"])
    assert not any("controls" in key for key in rules["follower-1-puts"]["key_exprs"])  # one follower: no Batch
    assert rules["follower-1-puts"]["flows"] == ["ingress"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["follower-2"] == {"id": "follower-2", "cert_common_names": ["follower-2"],
                                      "usernames": ["follower-2"]}
    observer = [p["rules"] for p in acl["policies"] if "observer" in p["subjects"]]
    assert observer == [["read", "forward", "deliver"], ["observer-asks"]]  # it may subscribe and ask, not publish


def test_the_policy_is_the_protocol_table_for_every_role():
    """Each role's puts, answers, queries and tokens are exactly the rows (bus.protocol) it sends,
    on its own followers' keys and, for a process of several, its own session's Batch key."""
    agents = agent_roles([1, 2, 3, 7, 9], 2)  # processes of 1, 2 and of 3, 7; follower 9 alone
    assert [(a.name, a.followers) for a in agents] == [("process-1", (1, 2)), ("process-3", (3, 7)),
                                                       ("follower-9", (9,))]
    rules = {r["id"]: r for r in access_control(agents)["rules"]}
    granted = {(rule_id.rsplit("-", 1)[0], rule_id.rsplit("-", 1)[1], key)
               for rule_id, rule in rules.items() if rule_id.endswith(tuple(ACTIONS)) for key in rule["key_exprs"]}
    expected = set()
    subjects = [("plant", Role.PLANT, "*", "*"), ("observer", Role.OBSERVER, None, None)]
    subjects += [(a.name, Role.PROCESS if a.session else Role.FOLLOWER, a.followers, a.session) for a in agents]
    for name, role, followers, session in subjects:
        for r in ROWS:
            action = {Transport.PUT: "puts", Transport.QUERY: "asks", Transport.TOKEN: "tokens"}[r.transport]
            doers = [(action, r.senders)] + ([("answers", r.receivers)] if r.transport is Transport.QUERY else [])
            for act, roles in doers:
                if role not in roles:
                    continue
                values = {"follower": followers if followers != "*" else ["*"], "session": [session] if session
                          else [], "fault": ["*"], None: [""]}[r.variable]
                head, _, last = key_pattern(r, "*").rpartition("/")
                expected |= {(name, act, f"{head}/{v}" if r.variable else f"{head}/{last}") for v in values}
    assert granted == expected
    assert ("process-3", "puts", f"sff/*/controls/{agents[1].session}") in granted  # its own Batch key, no other's
    assert not any(k.startswith("sff/*/controls/") for n, a, k in granted if n == "process-3" and agents[1].session not in k)
    for kind in ("controls", "slidings"):  # a process of several puts its Batches on its own session's keys, no other's
        assert ("process-3", "puts", f"sff/*/{kind}/{agents[1].session}") in granted
        assert not any(k.startswith(f"sff/*/{kind}/") for n, a, k in granted if n in ("follower-9", "plant"))


def test_a_process_of_several_gets_one_config_with_its_own_session_id(tmp_path):
    written = make_deployment(tmp_path, [1, 2, 3], followers_per_process=3)
    assert [p.name for p in written] == ["plant.json5", "router.json5", "observer.json5", "agent-1.json5"]
    config = _json(tmp_path / "agent-1.json5")
    cert = x509.load_pem_x509_certificate((tmp_path / "process-1.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "process-1"
    assert config["transport"]["auth"]["usrpwd"]["user"] == "process-1"
    policy = {r["id"]: r for r in _json(tmp_path / "plant.json5")["access_control"]["rules"]}
    assert f"sff/*/controls/{config['id']}" in policy["process-1-puts"]["key_exprs"]
    # Zenoh takes the id as it is: the session the plant sees is the one the policy names.
    conf = session_config(listen=["tcp/127.0.0.1:0"], mode="client", zenoh_config=tmp_path / "agent-1.json5")
    assert json.loads(conf.get_json("id")) == config["id"]


def test_sff_certs_groups_the_followers_as_sff_run_does(tmp_path, capsys):
    assert main(["certs", str(tmp_path / "d"), "--scenario", "ring10", "--followers-per-process", "4"]) == 0
    assert sorted(p.name for p in (tmp_path / "d").glob("agent-*.json5")) == ["agent-1.json5", "agent-5.json5",
                                                                              "agent-9.json5"]
    assert agent_groups(list(range(1, 11)), 4) == [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10]]


# Each case starts an interpreter (0.6 s): one in the unit tier, the others in the slow tier (CI runs both).
@pytest.mark.parametrize("args, says", [
    (["--plant-endpoint", "tcp/10.0.0.1:7447"], "a secured endpoint is tls/HOST:PORT"),
    pytest.param(["--plant-endpoint", "tls/10.0.0.1"], "expected tls/HOST:PORT", marks=pytest.mark.slow),
    pytest.param(["--plant-endpoint", "tls/0.0.0.0:7447"], "not a wildcard", marks=pytest.mark.slow),
    pytest.param(["--router-endpoint", "tls/r:99999"], "--router-endpoint", marks=pytest.mark.slow),
    pytest.param(["--scenario", "no-such-scenario"], "no-such-scenario", marks=pytest.mark.slow),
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
