"""The Dask cluster's TLS material (scenarios.ops.dask_tls) and what a sweep accepts as a scheduler
(issue 25, item 5): tls:// with the certificates of `sff certs`, tcp:// only with --insecure."""

from __future__ import annotations

import copy
import stat

import pytest
import yaml
from cryptography import x509

from sff.scenarios.cli import main
from sff.scenarios.launch.cluster import cluster_security
from sff.scenarios.ops.certs import make_deployment
from sff.scenarios.ops.dask_tls import ROLES, DaskTLS, DaskTLSError
from sff.scenarios.spec.loader import ScenarioError


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    directory = tmp_path_factory.mktemp("certs")
    make_deployment(directory, [1, 2, 3])
    return directory


def test_every_role_has_a_certificate_of_the_dask_authority_not_of_the_zenoh_one(certs):
    dask_ca = x509.load_pem_x509_certificate((certs / "dask" / "ca.pem").read_bytes())
    zenoh_ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    assert dask_ca.subject != zenoh_ca.subject and dask_ca.public_key() != zenoh_ca.public_key()
    for role in ROLES:
        cert = x509.load_pem_x509_certificate((certs / "dask" / f"{role}.pem").read_bytes())
        cert.verify_directly_issued_by(dask_ca)
        with pytest.raises(ValueError):
            cert.verify_directly_issued_by(zenoh_ca)
        assert stat.S_IMODE((certs / "dask" / f"{role}.key").stat().st_mode) == 0o600


def test_a_roles_dask_configuration_gives_dask_the_same_security(certs):
    import dask
    from distributed.security import Security

    for role in ROLES:  # merged into Dask's configuration as Dask merges ~/.config/dask/*.yaml
        config = dask.config.update(copy.deepcopy(dask.config.config),
                                    yaml.safe_load((certs / "dask" / f"{role}.yaml").read_text()))
        with dask.config.set(config):
            from_config = Security()
        ours = DaskTLS.of(certs, role).security()
        assert from_config.require_encryption and ours.require_encryption
        for field in ("tls_ca_file", f"tls_{role}_cert", f"tls_{role}_key"):
            assert getattr(from_config, field) == getattr(ours, field) and getattr(ours, field)


def test_a_tls_scheduler_takes_the_client_certificate(certs):
    security = cluster_security("tls://127.0.0.1:8786", certs, insecure=False)
    assert security.require_encryption and security.tls_client_cert == str(certs / "dask" / "client.pem")


@pytest.mark.parametrize("scheduler, certs_given, insecure, says", [
    ("tcp://127.0.0.1:8786", False, False, "refused: a plain tcp:// Dask scheduler authenticates no one: anyone who "
                                           "reaches it runs code on the workers"),
    ("127.0.0.1:8786", False, False, "refused"),  # Dask's default protocol is tcp
    ("tls://127.0.0.1:8786", False, False, "give --certs DIR"),
    ("tls://127.0.0.1:8786", True, True, "--insecure is for a tcp:// one"),
    ("tcp://127.0.0.1:8786", True, True, "is plain TCP"),
    ("ws://127.0.0.1:8786", False, True, "expected tls://HOST:PORT"),
])
def test_what_would_not_be_secured_is_refused_before_anything_starts(certs, scheduler, certs_given, insecure, says):
    with pytest.raises(ScenarioError) as info:
        cluster_security(scheduler, certs if certs_given else None, insecure)
    assert says in str(info.value)


def test_insecure_takes_a_plain_scheduler_with_a_warning(capsys):
    assert cluster_security("tcp://127.0.0.1:8786", None, insecure=True) is None
    assert "sff: warning: --insecure: a plain tcp:// Dask scheduler authenticates no one" in capsys.readouterr().err


def test_missing_material_is_named(tmp_path, certs):
    with pytest.raises(DaskTLSError, match=r"no .*dask/ca\.pem"):
        DaskTLS.of(tmp_path, "client")
    broken = tmp_path / "broken"
    (broken / "dask").mkdir(parents=True)
    for name in ("ca.pem", "worker.pem"):
        (broken / "dask" / name).write_bytes((certs / "dask" / name).read_bytes())
    (broken / "dask" / "worker.key").write_bytes((certs / "dask" / "client.key").read_bytes())  # another's key
    with pytest.raises(DaskTLSError, match="do not make a TLS context"):
        DaskTLS.of(broken, "worker")


@pytest.mark.parametrize("argv, says", [
    (["sweep", "paper", "--grid", "controller.kappa1=2,10", "--scheduler", "tcp://127.0.0.1:9"], "refused"),
    (["sweep", "paper", "--grid", "controller.kappa1=2,10", "--certs", "DIR"], "are for a cluster sweep"),
    (["cluster", "worker", "tcp://127.0.0.1:8786", "--certs", "DIR"], "the cluster speaks TLS only"),
    (["cluster", "scheduler", "--certs", "DIR"], "no DIR/dask/ca.pem"),
])
def test_the_cli_refuses_in_one_line_with_exit_2(tmp_path, monkeypatch, capsys, argv, says):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "sweep"
    assert main([*argv, *(["--out", str(out)] if argv[0] == "sweep" else [])]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()  # nothing started, not even the sweep's directory
