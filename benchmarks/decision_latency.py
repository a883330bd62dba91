"""Decision latency and update rate of the study's recipes: QMIX and GMM-QMIX, plain and with the sptf prior.

A decision here is what a deployed dispatcher pays per fleet decision: the env's observation
(``get_obs_array``, which with ``prior = "sptf"`` computes sptf's cost of every action of every truck) and masks,
then the network's greedy choice (``LearnedPolicy.act``). The env steps between decisions, untimed, through a
live shift of moderate-1 at --trucks trucks (8-hour shifts, restarted when they end), so states vary as in
service. The recipes are measured interleaved, --rounds rounds of --decisions decisions each (a noisy machine's
drift hits all alike); p50 / p95 / p99 per decision in ms, of the whole decision and of its two parts, in wall
time (``*_ms``) and in this thread's CPU time (``cpu_*_ms``: blind to the time other processes hold the core,
so on a shared machine it is the cost of the decision itself, while wall-time tails measure the machine).

Updates per wall-second: after one round of rollouts (the recipe's own env settings, epsilon 1), --updates
updates of the default batch (32 windows of 64 + 16 steps), replay sampling included, as training runs them;
median over the rounds (``updates_per_s`` in wall time, ``updates_per_cpu_s`` in CPU time). Untrained
weights (latency and update time do not depend on their values); GMM-QMIX's mixture is fitted on the env's own
observations first (as in inference_latency.py). One torch thread. One JSON object per recipe.

    python benchmarks/decision_latency.py [--trucks 10] [--rounds 5] [--decisions 1000] [--updates 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _common import add_json_option, emit, git_revision, use_json
from inference_latency import fit_on_env
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import EpisodeBuffer, LearnConfig, LearnedPolicy, Learner
from pitfleet.learn.runner import Runner
from pitfleet.mine import preset
from pitfleet.mine.routing import Router

PRIOR = {"prior": "sptf", "prior_beta": 5.0, "prior_margin": 1.0}
RECIPES = (("qmix", {"algo": "qmix", "prior": "none"}), ("qmix_prior", {"algo": "qmix", **PRIOR}),
           ("gmm_qmix", {"algo": "qmix_gmm", "prior": "none"}), ("gmm_qmix_prior", {"algo": "qmix_gmm", **PRIOR}))


def percentiles(times: list[float]) -> dict[str, float]:
    """p50 / p95 / p99 / mean in ms."""
    x = 1000 * np.asarray(times)
    return {"p50": round(float(np.percentile(x, 50)), 4), "p95": round(float(np.percentile(x, 95)), 4),
            "p99": round(float(np.percentile(x, 99)), 4), "mean": round(float(x.mean()), 4)}


class Case:
    """One recipe: its env (its own observation features), learner and deployed policy."""

    def __init__(self, name: str, settings: dict, trucks: int) -> None:
        self.name = name
        self.cfg = LearnConfig(**settings)
        self.mine = preset("moderate", 1).with_fleet_size(trucks)
        self.router = Router(self.mine)
        self.env = MineDispatchEnv(self.mine, self.cfg.env_config(hours=8.0, episode_limit=None), self.router)
        self.env.reset(0)
        self.learner = Learner(self.cfg, self.env.spec, torch.device("cpu"))
        if self.cfg.algo == "qmix_gmm":
            fit_on_env(self.learner, self.env, self.cfg)
        checkpoint = {"config": self.cfg.to_dict(), "learner": self.learner.state_dict(), "env_config": {},
                      "spec": self.env.spec.to_dict()}
        self.policy = LearnedPolicy(checkpoint, name)
        self.policy.reset(self.env.n_agents)
        self.seed = 0
        self.total: list[float] = []
        self.features: list[float] = []
        self.network: list[float] = []
        self.cpu_total: list[float] = []
        self.cpu_features: list[float] = []
        self.cpu_network: list[float] = []
        self.update_rates: list[float] = []
        self.update_cpu_rates: list[float] = []

    def decide(self, record: bool) -> None:
        """One decision (timed when ``record``), then one untimed env step."""
        c0, t0 = time.thread_time(), time.perf_counter()
        obs, masks = self.env.get_obs_array(), self.env.get_avail_actions()
        c1, t1 = time.thread_time(), time.perf_counter()
        actions = self.policy.act(obs, masks)
        c2, t2 = time.thread_time(), time.perf_counter()
        if record:
            self.total.append(t2 - t0)
            self.features.append(t1 - t0)
            self.network.append(t2 - t1)
            self.cpu_total.append(c2 - c0)
            self.cpu_features.append(c1 - c0)
            self.cpu_network.append(c2 - c1)
        _, terminated, truncated, _ = self.env.step(actions)
        if terminated or truncated:
            self.seed += 1
            self.env.reset(self.seed)
            self.policy.reset(self.env.n_agents)

    def updates(self, count: int) -> None:
        """One round of rollouts into a fresh buffer, then ``count`` timed updates (sampling included)."""
        cfg = self.cfg
        runner = Runner(cfg, self.learner.agent, lambda slot, test_set: MineDispatchEnv(
            self.mine, cfg.env_config(episode_limit=None), self.router), torch.device("cpu"))
        rng = np.random.default_rng(len(self.update_rates))
        results = runner.run(list(range(cfg.n_envs)), [None] * cfg.n_envs, 1.0, rng)
        limit = max(r.steps for r in results)
        env = self.env
        buffer = EpisodeBuffer(256, limit, env.n_agents, env.obs_size, env.state_size, env.n_actions,
                               np.random.default_rng(0))
        for r in results:
            buffer.insert(r.episode)
        c, t = time.thread_time(), time.perf_counter()
        for _ in range(count):
            self.learner.update(buffer.sample(cfg.batch_size, cfg.window, cfg.burn_in), env_steps=1000)
        self.update_rates.append(count / (time.perf_counter() - t))
        self.update_cpu_rates.append(count / (time.thread_time() - c))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trucks", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument("--updates", type=int, default=20)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    torch.set_num_threads(1)
    cases = [Case(name, settings, args.trucks) for name, settings in RECIPES]
    for case in cases:  # warm-up: routes, caches, first calls
        for _ in range(100):
            case.decide(record=False)
    for _ in range(args.rounds):
        for case in cases:
            for _ in range(args.decisions):
                case.decide(record=True)
        if args.updates:
            for case in cases:
                case.updates(args.updates)
    revision = git_revision()
    for case in cases:
        nested = {"decision_ms": percentiles(case.total), "features_ms": percentiles(case.features),
                  "network_ms": percentiles(case.network), "cpu_decision_ms": percentiles(case.cpu_total),
                  "cpu_features_ms": percentiles(case.cpu_features), "cpu_network_ms": percentiles(case.cpu_network)}
        # the same figures flat (e.g. cpu_network_p95_ms), for a docs table block, which reads top-level fields
        flat = {f"{name[:-3]}_{stat}_ms": value for name, stats in nested.items() for stat, value in stats.items()}
        emit({"bench": "decision_latency", "revision": revision, "recipe": case.name, "trucks": args.trucks,
              "decisions": len(case.total), **nested, **flat,
              "updates_per_s": round(float(np.median(case.update_rates)), 2) if case.update_rates else None,
              "updates_per_cpu_s": round(float(np.median(case.update_cpu_rates)), 2) if case.update_cpu_rates
              else None,
              "batch": f"{case.cfg.batch_size} x ({case.cfg.window} + {case.cfg.burn_in}) steps"})


if __name__ == "__main__":
    main()
