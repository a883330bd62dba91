"""Serving a checkpoint: an untrained residual-``sptf`` checkpoint answers every assignment as the ``sptf`` service
does; a checkpoint of another mine shape is one line at startup naming ``--policy``."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import pytest
import torch

from pitfleet.cli.main import main
from pitfleet.dispatch import make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.errors import PitfleetError
from pitfleet.learn import LearnConfig, LearnedPolicy, save_checkpoint
from pitfleet.learn.checkpoint import untrained_checkpoint as untrained_data
from pitfleet.mine import preset
from pitfleet.mine.model import Mine
from pitfleet.serve.app import ServiceConfig, create_app
from pitfleet.serve.auth import TokenTable, parse_tokens
from pitfleet.serve.fms import run_fms
from pitfleet.serve.policy import load_policy, sha256_file
from pitfleet.sim import SimConfig, simulate

from .conftest import DISPATCH, READ, TOKENS, auth, fleet_body, idle_event

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

PRIOR = LearnConfig(prior="sptf", hidden=16, site_head_width=8, mixer_embed=8, seed=5)
"""a small residual-sptf learner (the prior tests' settings)"""


def untrained_checkpoint(mine: Mine, path: Path, cfg: LearnConfig = PRIOR, noise_seed: int | None = None) -> Path:
    """A checkpoint written before any update (its greedy policy is the prior: ``sptf``), for ``mine``; with
    ``noise_seed``, seeded noise on every agent weight (a policy of its own, whose GRU state matters)."""
    env = MineDispatchEnv(mine, cfg.env_config(decision_window_s=0.0))
    data = untrained_data(cfg, env, weights_seed=0 if noise_seed is None else noise_seed)
    if noise_seed is not None:
        gen = torch.Generator().manual_seed(noise_seed)
        data["learner"]["agent"] = {k: v + 0.5 * torch.randn(v.shape, generator=gen) if v.is_floating_point() else v
                                    for k, v in data["learner"]["agent"].items()}
    return save_checkpoint(data, path)


def service(mine: Mine, policy: Any) -> TestClient:
    """A service of ``mine`` (entered; the caller exits it)."""
    config = ServiceConfig(mine=mine, policy=policy, tokens=TokenTable(parse_tokens(TOKENS, ";", "test")),
                           deadline_ms=5000)
    client = TestClient(create_app(config), raise_server_exceptions=False)
    client.__enter__()
    return client


def answers(client: TestClient, mine: Mine) -> list[tuple[str | None, int, str, str | None]]:
    """The assignments of every truck through a short script of events (inbound trucks build up, then the
    shovel the first trucks were sent to breaks down)."""
    assert client.put("/v1/fleet", json=fleet_body(mine), headers=auth(DISPATCH)).status_code == 200
    events = [idle_event(mine, i, 0) for i in range(mine.n_trucks)]
    assert client.post("/v1/events", json={"events": events}, headers=auth(DISPATCH)).status_code == 200
    out = []
    for i in range(mine.n_trucks):
        answer = client.post("/v1/assignments", json={"truck_id": f"truck_{i}"}, headers=auth(DISPATCH)).json()
        out.append((answer["site"], answer["route"], answer["source"], answer["reason"]))
        if answer["site"] is not None:  # the truck drives there: the next trucks see it inbound
            event = {"seq": 1, "time_s": 5.0 * (i + 1), "type": "state", "truck_id": f"truck_{i}",
                     "state": "travel_empty", "site": answer["site"], "eta_s": 60.0 + 30.0 * i}
            assert client.post("/v1/events", json={"events": [event]}, headers=auth(DISPATCH)).status_code == 200
        if i == 2 and answer["site"] is not None:
            event = {"seq": 0, "time_s": 20.0, "type": "breakdown", "site": answer["site"]}
            assert client.post("/v1/events", json={"events": [event]}, headers=auth(DISPATCH)).status_code == 200
    return out


def test_an_untrained_checkpoint_is_served_and_answers_as_the_sptf_service(small_mine, tmp_path):
    path = untrained_checkpoint(small_mine, tmp_path / "untrained.pt")
    policy = load_policy(str(path), sha256_file(path), small_mine)
    assert policy.kind == "checkpoint" and policy.sha256 == sha256_file(path)
    served = service(small_mine, policy)
    reference = service(small_mine, load_policy("sptf"))
    try:
        ours, theirs = answers(served, small_mine), answers(reference, small_mine)
        assert [a[2] for a in ours] == ["policy"] * small_mine.n_trucks  # never the fallback
        assert [a[:2] for a in ours] == [a[:2] for a in theirs]
        assert len({a[0] for a in ours}) > 1  # the breakdown moved later choices elsewhere
        model = served.get("/v1/models", headers=auth(READ)).json()
        assert model["kind"] == "checkpoint" and model["sha256"] == sha256_file(path)
    finally:
        served.__exit__(None, None, None)
        reference.__exit__(None, None, None)


def test_a_checkpoint_of_another_mine_shape_is_refused_in_one_line(small_mine, tmp_path, capsys, monkeypatch):
    path = untrained_checkpoint(small_mine, tmp_path / "moderate.pt")
    other = preset("difficult", 1)
    with pytest.raises(PitfleetError, match=r"^--policy: .*does not fit mine .*; serve a checkpoint trained on"):
        load_policy(str(path), None, other)
    with pytest.raises(PitfleetError, match=r"--policy: .* is a checkpoint; it is served on a mine"):
        load_policy(str(path))
    monkeypatch.chdir(tmp_path)
    code = main(["serve", "--mine", "difficult", "--policy", str(path), "--insecure-local"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("pitfleet: error: --policy: ")
    assert "does not fit mine" in err and "serve a checkpoint trained on a mine of this shape" in err


def test_a_shift_through_the_service_on_an_untrained_checkpoint_is_the_sptf_shift(make_client, tmp_path):
    """End to end (the simulated FMS): every assignment from the checkpoint, the shift's KPIs ``sptf``'s exactly."""
    mine = preset("moderate", 1).with_fleet_size(5)
    config = SimConfig(hours=0.5, seed=3)
    client = make_client(str(untrained_checkpoint(mine, tmp_path / "untrained.pt")), mine=mine,
                         deadline_ms=5000)
    stats: dict[str, Any] = {}
    got = run_fms(mine, client, DISPATCH, config, stats=stats)
    expected = simulate(mine, make_dispatcher("sptf"), config)
    assert got.to_dict() | {"policy": ""} == expected.to_dict() | {"policy": ""}
    assert stats["sources"] == {"policy": stats["assignments"]} and stats["assignments"] > 10


GRU_SERVICE_TOLERANCE = 0.10
"""how far a GRU checkpoint's shift through the service may differ from the evaluated one (docs/guide/serve.md):
a GRU state advances on every truck's observation at every decision, and the service observes a truck between its
reports only as last reported (a travelling truck does not move in its mirror); with this recipe most noise seeds
give the evaluated shift exactly and some do not (benchmarks/serve_checkpoint_gap.py, docs/results/service.md;
the earlier unseeded initialisations differed by more, both ways). The same requests in process are exact
(test_one_request_per_truck_replays_the_moments_step), and so is an mlp agent."""


@pytest.mark.parametrize("noise_seed", [1, 2, 3, 4])
def test_a_shift_through_the_service_on_a_gru_checkpoint_is_near_the_evaluated_shift(make_client, tmp_path,
                                                                                     noise_seed):
    """A policy of its own (noisy weights, a GRU agent): the FMS asks truck by truck and every answer comes
    from the policy; the shift's tons are within ``GRU_SERVICE_TOLERANCE`` of ``pitfleet evaluate``'s."""
    mine = preset("moderate", 1).with_fleet_size(5)
    path = untrained_checkpoint(mine, tmp_path / "noisy.pt", noise_seed=noise_seed)
    policy = LearnedPolicy.load(path)
    expected = policy.run_episode(policy.make_env(mine, hours=0.5), 3)
    client = make_client(str(path), mine=mine, deadline_ms=5000)
    stats: dict[str, Any] = {}
    got = run_fms(mine, client, DISPATCH, SimConfig(hours=0.5, seed=3), stats=stats)
    assert stats["sources"] == {"policy": stats["assignments"]} and stats["assignments"] > 0
    assert abs(got.tons_delivered - expected.tons_delivered) <= GRU_SERVICE_TOLERANCE * expected.tons_delivered
    # a policy of its own, not sptf's: otherwise the comparison says nothing about the GRU's states
    sptf = simulate(mine, make_dispatcher("sptf"), SimConfig(hours=0.5, seed=3))
    assert expected.tons_delivered != sptf.tons_delivered
