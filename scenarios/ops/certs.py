"""``sff certs``: the keys, certificates and Zenoh configs of a secured deployment.

One certificate authority; one key and certificate per role (``plant``, ``router``,
``follower-I``), each certificate's common name being the role, so that Zenoh's access control
can name the session that sent a message; one user name and password per role; and one Zenoh
JSON5 config per process:

- ``plant.json5`` listens on the plant's endpoint (``tls/HOST:PORT``) with mutual TLS and checks
  user names and passwords against ``users.txt``. Its access-control policy denies by default and
  lets each session publish only its own keys: follower I its ``sliding/I``, ``control/I`` and
  ``checkpoint/I`` (and its liveliness token, its report queryable), the plant its states, its
  progress, its stop and its queryables. Every authenticated role may subscribe; a query reaches
  only the queryable that expects it (follower I: its own checkpoint; the plant: the reports).
- ``agent-I.json5`` connects to the plant (or, with ``--router-endpoint``, to the router) as a
  Zenoh client: the plant's (or router's) session routes its messages to the other followers, so
  an agent needs no listening port and no neighbour's address.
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

from bus.auth import RunKey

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


def access_control(follower_ids: list[int]) -> dict:
    """Zenoh's access-control policy for the plant's and the router's sessions: deny by default;
    each role publishes only its own keys (a put of follower 1 on ``control/2`` is dropped at the
    hub's ingress, before any subscriber); every authenticated role may subscribe; queries reach
    only the queryables that expect them: anyone's the scenario and the live list, follower I's
    its own checkpoint, the plant's the followers' reports (and the launcher's faults)."""
    read = {"id": "read", "messages": ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"],
            "flows": ["ingress", "egress"], "permission": "allow", "key_exprs": ["sff/**"]}
    ask = {"id": "ask", "messages": ["query"], "flows": ["ingress"], "permission": "allow",
           "key_exprs": ["sff/*/scenario", "sff/*/live"]}
    # A query the hub forwards was checked where it came in.
    forward = {"id": "forward", "messages": ["query"], "flows": ["egress"], "permission": "allow",
               "key_exprs": ["sff/**"]}
    plant_asks = {"id": "plant-asks", "messages": ["query"], "flows": ["ingress"], "permission": "allow",
                  "key_exprs": ["sff/*/report/*", "sff/*/fault/*"]}
    # What leaves the hub towards any authenticated session was checked where it came in.
    deliver = {"id": "deliver", "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
               "flows": ["egress"], "permission": "allow", "key_exprs": ["sff/**"]}
    plant = {"id": "plant-writes", "messages": ["put", "reply", "declare_queryable", "liveliness_token"],
             "flows": ["ingress"], "permission": "allow",
             "key_exprs": ["sff/*/state/*", "sff/*/progress", "sff/*/stop", "sff/*/scenario", "sff/*/live",
                           "sff/*/checkpoint/*", "sff/*/alive/plant"]}
    relay = {"id": "router-relays", "messages": ["put", "reply", "declare_queryable", "liveliness_token", "query"],
             "flows": ["ingress"], "permission": "allow", "key_exprs": ["sff/**"]}
    rules, subjects, policies = [read, ask, forward, deliver, plant, plant_asks, relay], [], []
    roles = ["plant", "router", "observer", *map(follower_role, follower_ids)]
    # A follower (or the observer) always connects, so the hub has checked both its certificate and its password. The
    # plant and the router also accept connections: on the link the router opens to the plant, the
    # router has seen the plant's certificate but no password (passwords go to the listener only).
    for role in roles:
        subjects.append({"id": role, "cert_common_names": [role]}
                        | ({"usernames": [role]} if role not in ("plant", "router") else {}))
    for fid in follower_ids:
        rules.append({"id": f"{follower_role(fid)}-writes",
                      "messages": ["put", "reply", "declare_queryable", "liveliness_token"],
                      "flows": ["ingress"], "permission": "allow",
                      "key_exprs": [f"sff/*/sliding/{fid}", f"sff/*/control/{fid}", f"sff/*/checkpoint/{fid}",
                                    f"sff/*/report/{fid}", f"sff/*/alive/agent/{fid}"]})
        rules.append({"id": f"{follower_role(fid)}-asks", "messages": ["query"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": [f"sff/*/checkpoint/{fid}"]})
    policies.append({"id": "everyone-reads", "rules": ["read", "ask", "forward", "deliver"], "subjects": roles})
    policies.append({"id": "plant", "rules": ["plant-writes", "plant-asks"], "subjects": ["plant"]})
    policies.append({"id": "router", "rules": ["router-relays"], "subjects": ["router"]})
    for fid in follower_ids:
        policies.append({"id": follower_role(fid), "rules": [f"{follower_role(fid)}-writes", f"{follower_role(fid)}-asks"],
                         "subjects": [follower_role(fid)]})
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
                    router_endpoint: str | None = None) -> list[Path]:
    """Write the CA, a certificate per role, ``users.txt`` and the Zenoh configs to ``directory``;
    returns the configs written."""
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
    roles = {"plant": [plant_at.san()], "router": [router_at.san()], "observer": [],
             **{follower_role(fid): [] for fid in follower_ids}}
    passwords = {role: secrets.token_urlsafe(24) for role in roles}
    users = directory / "users.txt"
    fd = os.open(users, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.writelines(f"{role}:{password}\n" for role, password in passwords.items())
    RunKey.generate().write(directory / "run.key")  # optional: for --run-key-file (bus.auth)
    acl = access_control(follower_ids)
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
    for fid in follower_ids:
        key, cert = files[follower_role(fid)]
        path = directory / f"agent-{fid}.json5"
        _write_json5(path, f"the agent of follower {fid}: a client of {hub.locator}",
                     _config("client", [], [hub.locator], _tls(ca_path, key, cert, False), follower_role(fid),
                             passwords[follower_role(fid)], None, None))
        written.append(path)
    from scenarios.ops.dask_tls import DASK_DIR, write_dask_tls  # (it signs with Authority)

    write_dask_tls(directory / DASK_DIR)  # a CA of its own: no Zenoh certificate opens the Dask cluster
    return written
