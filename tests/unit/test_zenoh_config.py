"""Bring-your-own Zenoh config: merged under what sff owns, and clear one-line errors."""

import json
import socket

import pytest

from sff.bus.session import SessionError, open_session, session_config
from sff.scenarios.cli import build_parser


def write(tmp_path, text: str):
    path = tmp_path / "zenoh.json5"
    path.write_text(text)
    return path


def test_the_files_settings_and_endpoints_are_kept_and_sffs_owned_settings_win(tmp_path):
    path = write(tmp_path, """{
      // a user's file: its own listen endpoint, gossip on, a larger batch size
      listen: { endpoints: ["tcp/127.0.0.1:17801"] },
      scouting: { gossip: { enabled: true } },
      transport: { link: { tx: { batch_size: 4096 } } },
    }""")
    conf = session_config(listen=["tcp/127.0.0.1:17802"], lease_s=0.25, zenoh_config=path)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17801", "tcp/127.0.0.1:17802"]
    assert conf.get_json("scouting/gossip/enabled") == "true"  # the file may change what sff only defaults
    assert conf.get_json("transport/link/tx/batch_size") == "4096"
    assert conf.get_json("transport/link/tx/lease") == "250"  # owned by sff
    assert conf.get_json("scouting/multicast/enabled") == "false"  # sff's default where the file is silent


def test_an_agents_open_does_not_wait_for_peers_unless_its_file_says_so(tmp_path):
    """sff run's agents start beside the peers they connect to: their open returns at once instead
    of waiting out Zenoh's scouting delay for an endpoint that is not listening yet."""
    assert json.loads(session_config(connect=["tcp/127.0.0.1:17803"]).get_json("scouting/delay")) is None  # Zenoh's 500 ms
    assert session_config(connect=["tcp/127.0.0.1:17803"], wait_for_peers=False).get_json("scouting/delay") == "0"
    path = write(tmp_path, "{ scouting: { delay: 200 } }")
    assert session_config(zenoh_config=path, wait_for_peers=False).get_json("scouting/delay") == "200"


@pytest.mark.parametrize("text, says", [
    ('{ transport: { link: { tx: { lease: 3000 } } } }', "sets transport/link/tx/lease = 3000, but sff sets it to 500"),
    ('{ mode: "router" }', 'sets mode = "router", but sff sets it to "peer"'),
    ('{ listen: { endpoints: [ "nonsense" ] } }', "Endpoints must be of the form"),
    ('{ this is not json5', "--zenoh-config"),
])
def test_a_file_that_conflicts_or_does_not_parse_is_one_line_naming_it(tmp_path, text, says):
    with pytest.raises(SessionError) as info:
        session_config(lease_s=0.5, zenoh_config=write(tmp_path, text))
    assert says in str(info.value) and "\n" not in str(info.value) and ".rs:" not in str(info.value)


def test_a_missing_file_names_itself(tmp_path):
    with pytest.raises(SessionError, match="--zenoh-config .*missing.json5: No such file"):
        session_config(zenoh_config=tmp_path / "missing.json5")


def test_endpoint_problems_are_one_line_naming_the_endpoint():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(SessionError) as info:
            open_session(listen=[f"tcp/127.0.0.1:{port}"])
        assert f"tcp/127.0.0.1:{port}" in str(info.value) and "Address already in use" in str(info.value)
    with pytest.raises(SessionError, match="invalid port value"):
        open_session(listen=["tcp/127.0.0.1:99999"])


def test_every_option_of_every_subcommand_is_described():
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    undescribed = [f"{name} {action.dest}" for name, sub in subparsers.choices.items() for action in sub._actions
                   if action.dest != "help" and not action.help]
    assert undescribed == []
