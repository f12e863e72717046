"""``[endpoints] heartbeat_timeout`` reaches the clients and the servers a master spawns."""

from __future__ import annotations

from pathlib import Path

import pytest
from railcosim.master.servers import ServerSpec, solver_endpoints
from railcosim.railway.oscillator_demo import SERVER_ARGV
from railcosim.railway.scenario import ScenarioError, load_scenario

CI = Path(__file__).resolve().parents[2] / "scenarios" / "ci.toml"


def test_spawned_servers_get_the_heartbeat_timeout():
    specs = {"upper": ServerSpec("mass1", tuple(SERVER_ARGV)),
             "lower": ServerSpec("mass2", tuple(SERVER_ARGV))}
    with solver_endpoints(specs, heartbeat_timeout=6.0) as eps:
        for ep in eps.values():
            assert ep.hello().result["limits"]["heartbeat_timeout"] == 6.0
    with solver_endpoints(specs) as eps:  # default: the protocol's
        assert eps["upper"].hello().result["limits"]["heartbeat_timeout"] == 2.0


def test_scenario_heartbeat_timeout_is_parsed_and_checked(tmp_path):
    assert load_scenario(CI).endpoints.heartbeat_timeout == 2.0
    text = CI.read_text()
    assert "[endpoints]" not in text
    good = tmp_path / "good.toml"
    good.write_text(text + "\n[endpoints]\nheartbeat_timeout = 10.0\n")
    assert load_scenario(good).endpoints.heartbeat_timeout == 10.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text + "\n[endpoints]\nheartbeat_timeout = 0\n")
    with pytest.raises(ScenarioError, match=r"endpoints\.heartbeat_timeout: must be > 0 s"):
        load_scenario(bad)
    # Beyond what the socket options can carry (ms in a C int; TTL in 100 ms units).
    for v in ("inf", "0.05", "1e6"):
        bad.write_text(text + f"\n[endpoints]\nheartbeat_timeout = {v}\n")
        with pytest.raises(ScenarioError, match=r"endpoints\.heartbeat_timeout"):
            load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"must be in 0\.1\.\.3600\.0 s, got inf"):
        load_scenario(CI).with_overrides(heartbeat_timeout=float("inf"))
