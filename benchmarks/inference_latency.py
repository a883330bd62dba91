"""Decision latency of a trained policy: one decision for the whole fleet (observations -> actions, masks
applied), single thread, over --decisions decisions per fleet size; mean and p95 in milliseconds.

Networks have the default sizes (weights as initialised: latency does not depend on them); observations and
masks are those of the moderate preset's env at each fleet size. One JSON object per line.

    python benchmarks/inference_latency.py [--algo qmix,vdn,dqn,qmix_gmm] [--decisions 10000] [--prior sptf]
        [--trucks 5,10,20,50,100]

``--prior sptf`` times the residual-Q policy (``LearnConfig.prior``) on an env with the heuristic cost
features; ``obs_ms`` is then the env's observation build (``get_obs_array``, costs included), for comparison.

For ``qmix_gmm`` the time includes the GMM posterior and its embedding (the mixture as first fitted on the
env's own observations).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.env import EnvConfig, MineDispatchEnv
from pitfleet.learn import LearnConfig, LearnedPolicy, Learner
from pitfleet.mine import preset


def fit_on_env(learner: Learner, env: MineDispatchEnv, cfg: LearnConfig, steps: int = 300) -> None:
    """Fit the learner's GMM on observations of a random-policy stretch of the env (then reset it)."""
    from pitfleet.learn.gmm import GMMSettings, fit_gmm

    rng = np.random.default_rng(0)
    encoder = learner.agent.encoder
    rows = []
    for _ in range(steps):
        rows.append(env.get_obs_array()[:, encoder.features.numpy()])
        masks = env.get_avail_actions()
        _, done, _, _ = env.step([int(rng.choice(np.flatnonzero(m))) for m in masks])
        if done:
            break
    params = fit_gmm(np.concatenate(rows), GMMSettings(k=cfg.gmm_k, covariance_type=cfg.gmm_covariance,
                                                       reg_covar=cfg.gmm_reg))
    encoder.load_params(params)
    learner.target_agent.encoder.load_params(params)
    env.reset(0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="qmix")
    parser.add_argument("--decisions", type=int, default=10_000)
    parser.add_argument("--prior", default="none", choices=["none", "sptf"])
    parser.add_argument("--trucks", default="5,10,20,50,100")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    torch.set_num_threads(1)
    revision = git_revision()
    for algo in args.algo.split(","):
        for trucks in [int(t) for t in args.trucks.split(",")]:
            env = MineDispatchEnv(preset("moderate", 1).with_fleet_size(trucks),
                                  EnvConfig(hours=1.0, prior_features=args.prior))
            cfg = LearnConfig(algo=algo, prior=args.prior)
            learner = Learner(cfg, env.spec, torch.device("cpu"))
            if cfg.algo == "qmix_gmm":
                fit_on_env(learner, env, cfg)
            checkpoint = {"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": {},
                          "spec": env.spec.to_dict()}
            policy = LearnedPolicy(checkpoint, f"{algo}-benchmark")
            obs, masks = env.get_obs_array(), env.get_avail_actions()
            policy.reset(trucks)
            for _ in range(200):  # warm-up
                policy.act(obs, masks)
            times = np.empty(args.decisions)
            for i in range(args.decisions):
                t = time.perf_counter()
                policy.act(obs, masks)
                times[i] = time.perf_counter() - t
            obs_times = np.empty(min(args.decisions, 2000))
            for i in range(len(obs_times)):
                t = time.perf_counter()
                env.get_obs_array()
                obs_times[i] = time.perf_counter() - t
            emit({"bench": "inference_latency", "revision": revision, "algo": algo, "prior": args.prior,
                  "trucks": trucks, "decisions": args.decisions, "mean_ms": round(1000 * float(times.mean()), 4),
                  "p95_ms": round(1000 * float(np.percentile(times, 95)), 4),
                  "obs_ms": round(1000 * float(np.median(obs_times)), 4)})


if __name__ == "__main__":
    main()
