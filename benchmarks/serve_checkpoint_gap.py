"""A noisy checkpoint's shift through the service against the same shift as ``pitfleet evaluate`` plays it.

For each agent network (``gru``, ``mlp``) and noise seed: an untrained residual-``sptf`` checkpoint with seeded
noise on every agent weight (a policy of its own; the recipe of tests/serve/test_checkpoint.py's
``untrained_checkpoint``), on moderate test set 1 with 5 trucks. Its shift as ``pitfleet evaluate`` plays it
(``LearnedPolicy.run_episode`` on the policy's env) is compared with the same shift (``--shift-seed``) played by the
simulated FMS against the service in process (``create_app`` behind fastapi's TestClient, ``run_fms``): a GRU
agent's state advances on every truck's observation at each decision, and the service sees a truck between its
reports only as last reported, so the two may differ. One row per (agent, noise seed): both shifts' tons, their
difference in percent of the evaluated tons, the service's assignments (and how many the policy answered), and
whether the evaluated shift differs from ``sptf``'s (otherwise the comparison says nothing about the policy);
then one summary row per agent: how many seeds are within ``--tolerance`` and the worst difference.

    python benchmarks/serve_checkpoint_gap.py [--agents gru,mlp] [--noise-seeds 1-8] [--hours 0.5]
        [--shift-seed 3] [--tolerance 0.10] [--json FILE]

The checkpoints are written into a temporary folder that is removed. Loopback only: nothing listens on a port.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import secrets
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import torch

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.dispatch import make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import LearnConfig, LearnedPolicy, save_checkpoint
from pitfleet.learn.checkpoint import untrained_checkpoint
from pitfleet.mine import preset
from pitfleet.mine.model import Mine
from pitfleet.serve.app import ServiceConfig, create_app
from pitfleet.serve.auth import TokenTable
from pitfleet.serve.fms import run_fms
from pitfleet.serve.policy import load_policy
from pitfleet.sim import SimConfig, simulate

AGENTS = ("gru", "mlp")
PRIOR = LearnConfig(prior="sptf", hidden=16, site_head_width=8, mixer_embed=8, seed=5)
"""a small residual-sptf learner (the settings of tests/serve/test_checkpoint.py)"""
NOISE_SCALE = 0.5
"""the standard deviation of the noise added to every floating-point agent weight"""
DIFFICULTY, TEST_SET, TRUCKS = "moderate", 1, 5


def noisy_checkpoint(mine: Mine, path: Path, cfg: LearnConfig, noise_seed: int) -> Path:
    """An untrained checkpoint of ``mine`` with seeded noise on every agent weight.

    The recipe of tests/serve/test_checkpoint.py's ``untrained_checkpoint(..., noise_seed=...)``: the initial
    weights from ``torch.manual_seed(noise_seed)`` inside a forked generator (the global one is left as it was),
    then ``NOISE_SCALE`` times normal noise from a generator of the noise seed on each floating-point weight.

    Args:
        mine: the mine the checkpoint is for.
        path: the file to write.
        cfg: the learner's settings (its ``agent`` picks the network).
        noise_seed: seeds both the initial weights and the noise.

    Returns:
        The written file.
    """
    data = untrained_checkpoint(cfg, MineDispatchEnv(mine, cfg.env_config(decision_window_s=0.0)),
                                weights_seed=noise_seed)
    gen = torch.Generator().manual_seed(noise_seed)
    data["learner"]["agent"] = {k: v + NOISE_SCALE * torch.randn(v.shape, generator=gen) if v.is_floating_point()
                                else v for k, v in data["learner"]["agent"].items()}
    return save_checkpoint(data, path)


def through_service(mine: Mine, path: Path, config: SimConfig) -> tuple[Any, dict[str, Any]]:
    """The shift of ``config`` played by the simulated FMS against the service of checkpoint ``path``, in process.

    Returns:
        The shift's KPIs and ``run_fms``'s counts (assignments, by source).
    """
    with warnings.catch_warnings():  # starlette's TestClient warns about its httpx backend
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    token = secrets.token_urlsafe(24)
    service = ServiceConfig(mine=mine, policy=load_policy(str(path), mine=mine), deadline_ms=5000,
                            tokens=TokenTable([("fms", token, frozenset({"read", "dispatch"}))]))
    stats: dict[str, Any] = {}
    with TestClient(create_app(service), raise_server_exceptions=False) as client:
        result = run_fms(mine, client, token, config, stats=stats)
    return result, stats


def measure(agent: str, noise_seed: int, hours: float, shift_seed: int, sptf_tons: float,
            folder: Path) -> dict[str, Any]:
    """One (agent, noise seed) row."""
    mine = preset(DIFFICULTY, TEST_SET).with_fleet_size(TRUCKS)
    path = noisy_checkpoint(mine, folder / f"{agent}-{noise_seed}.pt", dataclasses.replace(PRIOR, agent=agent),
                            noise_seed)
    start = time.perf_counter()
    policy = LearnedPolicy.load(path)
    evaluated = policy.run_episode(policy.make_env(mine, hours=hours), shift_seed)
    served, stats = through_service(mine, path, SimConfig(hours=hours, seed=shift_seed))
    wall_s = time.perf_counter() - start
    path.unlink()
    diff = served.tons_delivered - evaluated.tons_delivered
    return {"agent": agent, "noise_seed": noise_seed, "evaluate_tons": round(evaluated.tons_delivered, 1),
            "service_tons": round(served.tons_delivered, 1),
            "diff_pct": round(100.0 * diff / evaluated.tons_delivered, 2) if evaluated.tons_delivered else None,
            "kpis_equal": served.to_dict() | {"policy": ""} == evaluated.to_dict() | {"policy": ""},
            "assignments": stats.get("assignments", 0),
            "policy_answers": stats.get("sources", {}).get("policy", 0),
            "sptf_tons": round(sptf_tons, 1), "differs_from_sptf": evaluated.tons_delivered != sptf_tons,
            "wall_s": round(wall_s, 2)}


def summary(agent: str, rows: list[dict[str, Any]], tolerance: float) -> dict[str, Any]:
    """The summary row of one agent's rows: seeds within ``tolerance`` (a fraction) and the worst difference."""
    diffs = [r["diff_pct"] for r in rows if r["diff_pct"] is not None]
    worst = max(diffs, key=abs) if diffs else None
    return {"agent": agent, "noise_seed": "all", "seeds": len(rows),
            "within": sum(abs(d) <= 100.0 * tolerance for d in diffs), "tolerance_pct": round(100.0 * tolerance, 1),
            "equal": sum(r["kpis_equal"] for r in rows), "worst_diff_pct": worst,
            "differs_from_sptf": sum(r["differs_from_sptf"] for r in rows)}


def seeds_of(text: str) -> list[int]:
    """``1-8`` or ``1,3,5`` (or both, comma-separated) as a list of seeds; ValueError if malformed."""
    out: list[int] = []
    for item in text.split(","):
        low, dash, high = item.strip().partition("-")
        out.extend(range(int(low), int(high) + 1) if dash else [int(low)])
    if not out or any(s < 0 for s in out):
        raise ValueError(text)
    return out


def main() -> None:
    """Parse the options, run every (agent, noise seed) pair, print the rows."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", default=",".join(AGENTS), help=f"comma-separated, of {','.join(AGENTS)}")
    parser.add_argument("--noise-seeds", default="1-8", help="e.g. 1-8 or 1,2,5")
    parser.add_argument("--hours", type=float, default=0.5, help="shift length (default 0.5)")
    parser.add_argument("--shift-seed", type=int, default=3, help="the shift's seed (default 3)")
    parser.add_argument("--tolerance", type=float, default=0.10,
                        help="the summary counts seeds within this fraction of the evaluated tons (default 0.10)")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    bad = [a for a in agents if a not in AGENTS] or ([] if agents else [args.agents])
    if bad:
        parser.error(f"--agents: {bad[0]!r} is not an agent network; give some of {','.join(AGENTS)}")
    try:
        noise_seeds = seeds_of(args.noise_seeds)
    except ValueError:
        parser.error(f"--noise-seeds: cannot read {args.noise_seeds!r}; give e.g. 1-8 or 1,2,5 (seeds 0 or more)")
    if not 0 < args.hours <= 8:
        parser.error(f"--hours: {args.hours} is out of range; give above 0, at most 8")
    if args.shift_seed < 0:
        parser.error(f"--shift-seed: {args.shift_seed} is negative; give a seed of 0 or more")
    if not 0 <= args.tolerance < 1:
        parser.error(f"--tolerance: {args.tolerance} is out of range; give a fraction, e.g. 0.10")
    if importlib.util.find_spec("fastapi") is None:
        parser.error("the service needs the serve extra (fastapi): pip install 'pitfleet[serve]'")
    torch.set_num_threads(1)
    revision = git_revision()
    base = {"bench": "serve_checkpoint_gap", "revision": revision, "mine": f"{DIFFICULTY}-{TEST_SET}",
            "trucks": TRUCKS, "hours": args.hours, "shift_seed": args.shift_seed}
    mine = preset(DIFFICULTY, TEST_SET).with_fleet_size(TRUCKS)
    shift = SimConfig(hours=args.hours, seed=args.shift_seed)
    sptf_tons = simulate(mine, make_dispatcher("sptf"), shift).tons_delivered
    with tempfile.TemporaryDirectory(prefix="pitfleet-gap-") as tmp:
        for agent in agents:
            rows = [measure(agent, seed, args.hours, args.shift_seed, sptf_tons, Path(tmp)) for seed in noise_seeds]
            for row in rows:
                emit(base | row)
            emit(base | summary(agent, rows, args.tolerance))


if __name__ == "__main__":
    main()
