"""End to end: a shift whose decisions come from the service equals the same shift in process, exactly."""

from __future__ import annotations

import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.mine import preset
from pitfleet.serve.fms import run_fms
from pitfleet.sim import SimConfig, simulate

from .conftest import ADMIN, DISPATCH, auth


@pytest.mark.parametrize(("policy", "difficulty"), [("sptf", "moderate"), ("greedy", "difficult")])
def test_kpis_through_the_service_equal_the_in_process_shift(make_client, policy, difficulty):
    mine = preset(difficulty, 1).with_fleet_size(5)
    config = SimConfig(hours=0.5, seed=3)
    expected = simulate(mine, make_dispatcher(policy), config)
    client = make_client(policy, mine=mine)
    stats: dict = {}
    got = run_fms(mine, client, DISPATCH, config, stats=stats)
    assert got.to_dict() == expected.to_dict()
    assert stats["sources"] == {"policy": stats["assignments"]} and stats["assignments"] > 10
    decisions = client.get(f"/v1/decisions?limit={stats['assignments']}", headers=auth(DISPATCH)).json()
    assert len(decisions["decisions"]) == stats["assignments"]


def test_in_shadow_mode_the_fms_dispatches_by_its_own_rule(make_client):
    mine = preset("simple", 1).with_fleet_size(4)
    config = SimConfig(hours=0.5, seed=1)
    client = make_client("random", mine=mine)
    client.post("/v1/mode", json={"mode": "shadow"}, headers=auth(ADMIN))
    stats: dict = {}
    got = run_fms(mine, client, ADMIN, config, own_rule="sptf", stats=stats)
    # the service decided (random) and logged every decision, but the shift ran on the FMS's own sptf
    assert got.to_dict()["tons_delivered"] == simulate(mine, make_dispatcher("sptf"), config).tons_delivered
    assert stats["sources"] == {"policy": stats["assignments"]}
