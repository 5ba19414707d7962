"""``sff certs``: the keys, certificates and Zenoh configs of a secured deployment.

One certificate authority; one key and certificate per role (``plant``, ``router``, ``observer``
and one per agent process: ``follower-I`` for a process of one follower, ``process-I`` for a
process of several whose first follower is I), each certificate's common name being the role, so
that Zenoh's access control can name the session that sent a message; one user name and password
per role; and one Zenoh JSON5 config per process:

- ``plant.json5`` listens on the plant's endpoint (``tls/HOST:PORT``) with mutual TLS and checks
  user names and passwords against ``users.txt``. Its access-control policy is made from the
  protocol's table (``bus.protocol``): it denies by default and lets each role put, answer, ask
  and declare tokens only on the keys of the kinds it sends - an agent process for its own
  followers only (its ``sliding/I``, ``held/I``, ``control/I``, ``checkpoint/I``, ``report/I``,
  ``alive/agent/I``), a process of several also its own Batch key ``controls/<Z>`` (its config
  fixes its Zenoh session id Z), the plant its states, Batches, progress, stop and queryables.
  Every authenticated role may subscribe.
- ``agent-I.json5``, for the agent process whose first follower is I, connects to the plant (or,
  with ``--router-endpoint``, to the router) as a Zenoh client: the plant's (or router's) session
  routes its messages to the other followers, so an agent needs no listening port and no
  neighbour's address.
- ``router.json5`` is a relay for agents that cannot reach the plant directly: it listens on the
  router endpoint with the same TLS, passwords and policy, and connects to the plant.
- ``observer.json5`` is for ``sff watch`` (a ground station): a client that may subscribe and
  query, and publish nothing.
- ``run.key``: a run key for ``--run-key-file`` (``bus.auth``), should the plant and the agents
  also sign their messages (a second layer under the access control).
- ``dask/``: the Dask cluster's TLS material, under an authority of its own (scenarios.ops.dask_tls).

Keys are written owner-readable only (0600). The configs name the key and certificate files by
absolute path, so they are used from where ``sff certs`` wrote them (copy the directory whole).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from sff.bus.auth import RunKey
from sff.bus.protocol import Role, Row, Transport, answered_by, sent_by

VALID_DAYS = 365
DEFAULT_PLANT_ENDPOINT = "tls/127.0.0.1:7447"
DEFAULT_ROUTER_ENDPOINT = "tls/127.0.0.1:7448"


class CertsError(Exception):
    """Bad arguments for ``sff certs``; the message names what was wrong."""


@dataclass(frozen=True)
class Endpoint:
    locator: str  # tls/HOST:PORT
    host: str

    @staticmethod
    def parse(text: str, option: str) -> Endpoint:
        protocol, sep, address = text.partition("/")
        if not sep or protocol != "tls":
            raise CertsError(f"{option} {text!r}: a secured endpoint is tls/HOST:PORT")
        host, sep, port = address.rpartition(":")
        host = host.strip("[]")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise CertsError(f"{option} {text!r}: expected tls/HOST:PORT with a port in 1-65535")
        if host in ("0.0.0.0", "::"):
            raise CertsError(f"{option} {text!r}: give the address the others connect to, not a wildcard")
        return Endpoint(text, host)

    def san(self) -> x509.GeneralName:
        try:
            return x509.IPAddress(ipaddress.ip_address(self.host))
        except ValueError:
            return x509.DNSName(self.host)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "sff"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


class Authority:
    """A certificate authority that signs one certificate per role."""

    def __init__(self, directory: Path, name: str = "sff CA") -> None:
        self.directory = directory
        self.key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        self.not_before, self.not_after = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)
        self.cert = (
            x509.CertificateBuilder().subject_name(_name(name)).issuer_name(_name(name))
            .public_key(self.key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(self.not_before).not_valid_after(self.not_after)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(self.key, hashes.SHA256())
        )
        _write_key(directory / "ca.key", self.key)
        _write_cert(directory / "ca.pem", self.cert)

    def issue(self, role: str, names: list[x509.GeneralName]) -> tuple[Path, Path]:
        """A key and a certificate for ``role`` (its common name), valid for a server at
        ``names`` and as a client; returns (key path, certificate path)."""
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder().subject_name(_name(role)).issuer_name(self.cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(self.not_before).not_valid_after(self.not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(names or [x509.DNSName(role)]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(self.key, hashes.SHA256())
        )
        key_path, cert_path = self.directory / f"{role}.key", self.directory / f"{role}.pem"
        _write_key(key_path, key)
        _write_cert(cert_path, cert)
        return key_path, cert_path


def follower_role(fid: int) -> str:
    return f"follower-{fid}"


@dataclass(frozen=True)
class AgentRole:
    """The certificate, password and config of one agent process: ``follower-I`` for a process of
    one follower, ``process-I`` for one of several (I its first follower). A process of several
    also has a Zenoh session id of its own, fixed in its config (``id``), so that the policy can
    name its Batch key (``controls/<Z>``)."""

    name: str
    followers: tuple[int, ...]
    session: str | None = None

    @property
    def config_name(self) -> str:
        return f"agent-{self.followers[0]}.json5"


def _session_id() -> str:
    """A Zenoh session id (32 hex digits) that Zenoh writes back unchanged (no zero at either end)."""
    while True:
        zid = secrets.token_hex(16)
        if zid[0] != "0" and zid[-1] != "0":
            return zid


def agent_roles(follower_ids: list[int], followers_per_process: int = 1) -> list[AgentRole]:
    """One role per agent process, the followers grouped as ``sff run --followers-per-process K``
    groups them."""
    from sff.scenarios.launch.launcher import agent_groups

    roles = []
    for group in agent_groups(follower_ids, followers_per_process):
        if len(group) == 1:
            roles.append(AgentRole(follower_role(group[0]), tuple(group)))
        else:
            roles.append(AgentRole(f"process-{group[0]}", tuple(group), _session_id()))
    return roles


def _keys(rows: list[Row], followers: list[str], session: str | None) -> list[str]:
    """The key expressions of ``rows`` for the followers and the session given ("*": any)."""
    keys: list[str] = []
    for r in rows:
        head = r.pattern.rpartition("/")[0]
        values = {"follower": followers, "session": [session] if session else [], "fault": ["*"]}.get(r.variable)
        for key in [f"sff/*/{head}/{v}" for v in values] if values is not None else [f"sff/*/{r.pattern}"]:
            if key not in keys:
                keys.append(key)
    return keys


# What each role may do on the keys of the rows (bus.protocol), as Zenoh's access control names it.
ACTIONS = {
    "puts": (["put"], lambda role: sent_by(role, Transport.PUT)),
    "answers": (["declare_queryable", "reply"], answered_by),
    "asks": (["query"], lambda role: sent_by(role, Transport.QUERY)),
    "tokens": (["liveliness_token"], lambda role: sent_by(role, Transport.TOKEN)),
}


def _role_rules(name: str, role: Role, followers: list[str], session: str | None) -> list[dict]:
    rules = []
    for action, (messages, rows_of) in ACTIONS.items():
        keys = _keys(rows_of(role), followers, session)
        if keys:
            rules.append({"id": f"{name}-{action}", "messages": messages, "flows": ["ingress"], "permission": "allow",
                          "key_exprs": keys})
    return rules


def access_control(agents: list[AgentRole]) -> dict:
    """Zenoh's access-control policy for the plant's and the router's sessions, made from the
    protocol's rows (``bus.protocol``): deny by default; each role puts, answers, asks and declares
    tokens only on the keys of the rows it sends, for its own followers (a put of follower 1 on
    ``control/2`` is dropped at the hub's ingress, before any subscriber) and, for a process of
    several, its own session's Batch key; every authenticated role may subscribe."""
    read = {"id": "read", "messages": ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"],
            "flows": ["ingress", "egress"], "permission": "allow", "key_exprs": ["sff/**"]}
    # A query the hub forwards was checked where it came in.
    forward = {"id": "forward", "messages": ["query"], "flows": ["egress"], "permission": "allow",
               "key_exprs": ["sff/**"]}
    # What leaves the hub towards any authenticated session was checked where it came in.
    deliver = {"id": "deliver", "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
               "flows": ["egress"], "permission": "allow", "key_exprs": ["sff/**"]}
    relay = {"id": "router-relays", "messages": ["put", "reply", "declare_queryable", "liveliness_token", "query"],
             "flows": ["ingress"], "permission": "allow", "key_exprs": ["sff/**"]}
    common = [read, forward, deliver]
    rules, subjects, policies = [*common, relay], [], []
    own = [("plant", Role.PLANT, ["*"], "*"), ("observer", Role.OBSERVER, [], None)]
    own += [(a.name, Role.FOLLOWER if a.session is None else Role.PROCESS, [str(f) for f in a.followers], a.session)
            for a in agents]
    roles = ["plant", "router", "observer", *(a.name for a in agents)]
    # A follower (or the observer) always connects, so the hub has checked both its certificate and its password. The
    # plant and the router also accept connections: on the link the router opens to the plant, the
    # router has seen the plant's certificate but no password (passwords go to the listener only).
    for name in roles:
        subjects.append({"id": name, "cert_common_names": [name]}
                        | ({"usernames": [name]} if name not in ("plant", "router") else {}))
    policies.append({"id": "everyone-reads", "rules": [r["id"] for r in common], "subjects": roles})
    policies.append({"id": "router", "rules": ["router-relays"], "subjects": ["router"]})
    for name, role, followers, session in own:
        mine = _role_rules(name, role, followers, session)
        rules += mine
        if mine:
            policies.append({"id": name, "rules": [r["id"] for r in mine], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _tls(ca: Path, key: Path, cert: Path, listens: bool) -> dict:
    tls = {"root_ca_certificate": str(ca), "connect_private_key": str(key), "connect_certificate": str(cert),
           "enable_mtls": True}
    if listens:
        tls |= {"listen_private_key": str(key), "listen_certificate": str(cert)}
    return tls


def _config(mode: str | None, listen: list[str], connect: list[str], tls: dict, user: str, password: str,
            users: Path | None, acl: dict | None) -> dict:
    usrpwd = {"user": user, "password": password} | ({"dictionary_file": str(users)} if users else {})
    config = {"listen": {"endpoints": listen}, "connect": {"endpoints": connect},
              "transport": {"link": {"tls": tls}, "auth": {"usrpwd": usrpwd}}}
    if mode is not None:
        config = {"mode": mode} | config
    if acl is not None:
        config["access_control"] = acl
    return config


def _write_json5(path: Path, header: str, config: dict) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # it holds a password
    with os.fdopen(fd, "w") as f:
        f.write(f"// {header}\n// Written by `sff certs`; a standard Zenoh config (JSON5).\n")
        f.write(json.dumps(config, indent=2) + "\n")


def make_deployment(directory: Path, follower_ids: list[int], plant_endpoint: str = DEFAULT_PLANT_ENDPOINT,
                    router_endpoint: str | None = None, followers_per_process: int = 1) -> list[Path]:
    """Write the CA, a certificate per role, ``users.txt`` and the Zenoh configs to ``directory``
    (an ``agent-I.json5`` per agent process, I its first follower, the followers grouped
    ``followers_per_process`` at a time as ``sff run`` groups them); returns the configs written."""
    plant_at = Endpoint.parse(plant_endpoint, "--plant-endpoint")
    router_at = Endpoint.parse(router_endpoint or DEFAULT_ROUTER_ENDPOINT, "--router-endpoint")
    if directory.exists() and not directory.is_dir():
        raise CertsError(f"{directory} exists and is not a directory")
    if directory.is_dir() and any(directory.iterdir()):
        raise CertsError(f"{directory} is not empty; sff certs writes a new authority into an empty directory")
    directory.mkdir(parents=True, exist_ok=True)
    directory = directory.resolve()
    ca = Authority(directory)
    ca_path = directory / "ca.pem"
    agents = agent_roles(follower_ids, followers_per_process)
    roles = {"plant": [plant_at.san()], "router": [router_at.san()], "observer": [], **{a.name: [] for a in agents}}
    passwords = {role: secrets.token_urlsafe(24) for role in roles}
    users = directory / "users.txt"
    fd = os.open(users, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.writelines(f"{role}:{password}\n" for role, password in passwords.items())
    RunKey.generate().write(directory / "run.key")  # optional: for --run-key-file (bus.auth)
    acl = access_control(agents)
    files = {role: ca.issue(role, names) for role, names in roles.items()}
    written = []
    plant_key, plant_cert = files["plant"]
    path = directory / "plant.json5"
    _write_json5(path, f"the plant: listens on {plant_at.locator} (mutual TLS, passwords, access control)",
                 _config(None, [plant_at.locator], [], _tls(ca_path, plant_key, plant_cert, True), "plant",
                         passwords["plant"], users, acl))
    written.append(path)
    router_key, router_cert = files["router"]
    path = directory / "router.json5"
    _write_json5(path, f"sff router: listens on {router_at.locator}, relays to the plant at {plant_at.locator}",
                 _config("router", [router_at.locator], [plant_at.locator],
                         _tls(ca_path, router_key, router_cert, True), "router", passwords["router"], users, acl))
    written.append(path)
    hub = router_at if router_endpoint else plant_at
    key, cert = files["observer"]
    path = directory / "observer.json5"
    _write_json5(path, f"sff watch: a client of {hub.locator} that may read, not publish",
                 _config("client", [], [hub.locator], _tls(ca_path, key, cert, False), "observer",
                         passwords["observer"], None, None))
    written.append(path)
    for agent in agents:
        key, cert = files[agent.name]
        path = directory / agent.config_name
        config = _config("client", [], [hub.locator], _tls(ca_path, key, cert, False), agent.name,
                         passwords[agent.name], None, None)
        if agent.session is not None:  # the policy names this session's Batch key
            config = {"id": agent.session} | config
        flies = (f"follower {agent.followers[0]}" if len(agent.followers) == 1 else
                 f"followers {', '.join(map(str, agent.followers))} (sff agent --id {' --id '.join(map(str, agent.followers))})")
        _write_json5(path, f"the agent process of {flies}: a client of {hub.locator}", config)
        written.append(path)
    from sff.scenarios.ops.dask_tls import DASK_DIR, write_dask_tls  # (it signs with Authority)

    write_dask_tls(directory / DASK_DIR)  # a CA of its own: no Zenoh certificate opens the Dask cluster
    return written
