"""Configuration through the real CLI: precedence of the sources and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import clean_env, run_cli

KEY = "0123456789abcdef" * 4
FORTY_PEERS = ",".join(f"127.0.0.1:{40000 + i}" for i in range(40))


def test_flag_beats_env_beats_file_beats_default(tmp_path: Path) -> None:
    cfg = tmp_path / "rover.toml"
    cfg.write_text('id = "from-file"\nteam = "file-team"\nhttp_port = 9001\nK = 8\n')
    env = clean_env(ROVER_AGENT_TEAM="env-team", ROVER_AGENT_HTTP_PORT="9002", ROVER_AGENT_SWARM_KEY=KEY)
    res = run_cli("run", "--config", str(cfg), "--http-port", "9003", "--print-config", env=env)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["id"] == "from-file"  # file only
    assert doc["team"] == "env-team"  # env over file
    assert doc["http_port"] == 9003  # flag over env over file
    assert doc["K"] == 8  # file over default
    assert doc["horizon"] == 15  # default
    assert doc["swarm_key"] == "**********"  # never printed


def test_yaml_file_and_every_contract_flag(tmp_path: Path) -> None:
    cfg = tmp_path / "rover.yaml"
    cfg.write_text("id: yaml-rover\ncontrol_rate_hz: 20\nrole: dd_blocker\n")
    res = run_cli(
        "run", "--config", str(cfg), "--id", "r7", "--team", "blue", "--http-host", "0.0.0.0",
        "--http-port", "8181", "--state-dir", str(tmp_path / "st"), "--driver", "mavsdk",
        "--mavlink-url", "udpin://0.0.0.0:14541", "--gossip-group", "239.1.2.3", "--gossip-port", "5000",
        "--swarm-key", KEY, "--token", "a-long-enough-token", "--print-config",
    )
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert (doc["id"], doc["team"], doc["role"], doc["control_rate_hz"]) == ("r7", "blue", "dd_blocker", 20.0)
    assert (doc["http_host"], doc["http_port"], doc["driver"]) == ("0.0.0.0", 8181, "mavsdk")
    assert (doc["gossip_group"], doc["gossip_port"]) == ("239.1.2.3", 5000)
    assert doc["state_dir"] == str(tmp_path / "st")


def test_example_config_is_valid() -> None:
    example = Path(__file__).resolve().parents[1] / "examples" / "rover.toml"
    res = run_cli("run", "--config", str(example), "--print-config")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["id"] == "rover-1"


@pytest.mark.parametrize(
    ("args", "env", "file_text", "expect"),
    [
        (["--swarm-key", "abc"], {}, None, "swarm_key (from --swarm-key): must be 64 hex digits"),
        ([], {"ROVER_AGENT_HTTP_PORT": "70000"}, None, "http_port (from ROVER_AGENT_HTTP_PORT)"),
        ([], {"ROVER_AGENT_GOSSIP_RECEIVE_INTERVAL_S": "2"}, None,
         "gossip_receive_interval_s (from ROVER_AGENT_GOSSIP_RECEIVE_INTERVAL_S)"),
        ([], {}, 'max_sped = 3.0\n', "unknown key 'max_sped'"),
        ([], {}, 'id = "unterminated\n', "is not valid TOML"),
        (["--ne-lat", "40.0"], {}, None, "field corners: north-east corner must lie north"),
        (["--driver", "tank"], {}, None, "driver (from --driver): Input should be 'sim' or 'mavsdk'"),
        (["--gossip-group", "10.0.0.1"], {}, None, "gossip_group (from --gossip-group): must be an IPv4 multicast"),
        (["--gossip-fanout", "-1"], {}, None, "gossip_fanout (from --gossip-fanout): Input should be greater than or equal to 0"),
        (["--insecure"], {"ROVER_AGENT_GOSSIP_FANOUT": "4"}, None, "gossip_fanout: a gossip fanout applies to unicast peers only"),
        (["--gossip-peers", FORTY_PEERS, "--gossip-fanout", "2", "--dropout-s", "6"], {}, None,
         "gossip_fanout: gossip fanout 2 over 40 peers: a peer would hear this rover only every 12.0 s"),
    ],
)
def test_invalid_config_is_one_line_exit_2(
    tmp_path: Path, args: list[str], env: dict[str, str], file_text: str | None, expect: str
) -> None:
    extra = list(args)
    if file_text is not None:
        cfg = tmp_path / "bad.toml"
        cfg.write_text(file_text)
        extra += ["--config", str(cfg)]
    res = run_cli("run", *extra, "--state-dir", str(tmp_path / "st"), env=clean_env(**env))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert expect in lines[0]
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "st").exists()  # nothing was started


def test_malformed_json_in_the_environment_is_a_one_line_error() -> None:
    env = clean_env(ROVER_AGENT_OBSTACLES='[{"id": "hangar", "polygon": [[40.08')
    res = run_cli("run", "--print-config", env=env)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == ["rover-agent run: invalid config: obstacles (from ROVER_AGENT_OBSTACLES): not valid JSON"]


def test_gossip_fanout_from_the_environment_with_unicast_peers(tmp_path: Path) -> None:
    env = clean_env(ROVER_AGENT_GOSSIP_FANOUT="4", ROVER_AGENT_GOSSIP_FANOUT_NEAR_M="25")
    res = run_cli("run", "--gossip-peers", f"rovers:47474,{FORTY_PEERS}", "--swarm-key", KEY, "--print-config", env=env)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert (doc["gossip_fanout"], doc["gossip_fanout_near_m"]) == (4, 25.0)
