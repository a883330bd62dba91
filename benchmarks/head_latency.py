"""Fleet-decision latency of four agent networks measured interleaved (so a noisy machine's drift hits all
alike): QMIX with the plain linear head, QMIX with the site head beside a per-action linear head, QMIX as it
is by default (site head, ``action_head = "shared"``) and GMM-QMIX (its mixture
fitted on the env's observations, as in inference_latency.py); 10 trucks on moderate-1, one thread,
``--rounds`` rounds of ``--decisions`` decisions each. One JSON object per network.

    python benchmarks/head_latency.py [--rounds 5] [--decisions 2000] [--trucks 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _common import add_json_option, emit, git_revision, use_json
from inference_latency import fit_on_env
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import LearnConfig, LearnedPolicy, Learner
from pitfleet.mine import preset

NETWORKS = (("qmix-linear-head", "qmix", False, "per_action"), ("qmix-per-action", "qmix", True, "per_action"),
            ("qmix", "qmix", True, "shared"), ("qmix_gmm", "qmix_gmm", True, "shared"))
"""(name, algo, site head, action head): the linear head alone, the site head beside one output per action
(the default before ``action_head = "shared"``), and the defaults of QMIX and GMM-QMIX"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--decisions", type=int, default=2000)
    parser.add_argument("--trucks", type=int, default=10)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    torch.set_num_threads(1)
    env = MineDispatchEnv(preset("moderate", 1).with_fleet_size(args.trucks), LearnConfig().env_config(hours=1.0))
    policies = {}
    for name, algo, site_head, action_head in NETWORKS:
        cfg = LearnConfig(algo=algo, site_head=site_head, action_head=action_head)
        learner = Learner(cfg, env.spec, torch.device("cpu"))
        if algo == "qmix_gmm":
            fit_on_env(learner, env, cfg)
        checkpoint = {"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": {},
                      "spec": env.spec.to_dict()}
        policies[name] = LearnedPolicy(checkpoint, name)
    obs, masks = env.get_obs_array(), env.get_avail_actions()
    times: dict[str, list[float]] = {name: [] for name in policies}
    for _ in range(args.rounds):
        for name, policy in policies.items():
            policy.reset(env.n_agents)
            for _ in range(200):  # warm-up
                policy.act(obs, masks)
            for _ in range(args.decisions):
                t = time.perf_counter()
                policy.act(obs, masks)
                times[name].append(time.perf_counter() - t)
    revision = git_revision()
    for name, ts in times.items():
        x = np.asarray(ts)
        emit({"bench": "head_latency", "revision": revision, "network": name, "trucks": args.trucks,
              "decisions": len(x), "mean_ms": round(1000 * float(x.mean()), 4),
              "p95_ms": round(1000 * float(np.percentile(x, 95)), 4)})


if __name__ == "__main__":
    main()
