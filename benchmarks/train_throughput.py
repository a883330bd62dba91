"""Training speed: env steps per second (rollout + updates), rollout overhead per step, and update time.

1. For 5, 10 and 20 trucks (moderate-1, default QMIX config, 8 envs side by side, 2-hour episodes, epsilon
   1): one round of rollouts timed in total and with the env's own calls (step, observations, state, masks)
   timed apart; ``overhead_ms_per_step`` is the rest (batched forward pass, action selection, recording) per
   env step. Then the round's default number of updates: ``steps_per_s`` counts both.
2. One update on a batch of 32 episodes x 100 steps x 5 trucks with the default network sizes:
   ``pitfleet.learn.Learner.update`` against the per-time-step reference (``reference_update.py``), medians
   of --repeat, side by side in one run.

    python benchmarks/train_throughput.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.env import EnvSpec, MineDispatchEnv
from pitfleet.learn import Episode, EpisodeBuffer, LearnConfig, Learner
from pitfleet.learn.runner import Runner
from pitfleet.mine import preset
from pitfleet.mine.routing import Router
from reference_update import reference_update


class Timed:
    """Accumulates the wall time spent in an env's own methods."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def wrap(self, env: MineDispatchEnv) -> MineDispatchEnv:
        for name in ("step", "get_obs_array", "get_state", "get_avail_actions", "reset"):
            fn = getattr(env, name)

            def timed(*args, fn=fn, **kwargs):
                t = time.perf_counter()
                try:
                    return fn(*args, **kwargs)
                finally:
                    self.seconds += time.perf_counter() - t

            setattr(env, name, timed)
        return env


def rollout_case(trucks: int, revision: str) -> None:
    torch.set_num_threads(1)
    cfg = LearnConfig()
    mine = preset("moderate", 1).with_fleet_size(trucks)
    router = Router(mine)
    timer = Timed()

    def make(slot, test_set):
        return timer.wrap(MineDispatchEnv(mine, cfg.env_config(), router))

    probe = MineDispatchEnv(mine, cfg.env_config(), router)  # the default config's env, prior features included
    learner = Learner(cfg, probe.spec, torch.device("cpu"))
    runner = Runner(cfg, learner.agent, make, torch.device("cpu"))
    rng = np.random.default_rng(0)
    runner.run(list(range(cfg.n_envs)), [None] * cfg.n_envs, 1.0, rng)  # warm routes and caches
    timer.seconds = 0.0
    t = time.perf_counter()
    results = runner.run(list(range(100, 100 + cfg.n_envs)), [None] * cfg.n_envs, 1.0, rng)
    rollout_s = time.perf_counter() - t
    steps = sum(r.steps for r in results)
    limit = max(r.steps for r in results)
    buffer = EpisodeBuffer(256, limit, probe.n_agents, probe.obs_size, probe.state_size, probe.n_actions,
                           np.random.default_rng(0))
    for r in results:
        buffer.insert(r.episode)
    t = time.perf_counter()
    for _ in range(cfg.updates_per_round):
        learner.update(buffer.sample(cfg.batch_size, cfg.window, cfg.burn_in_steps))
    update_s = time.perf_counter() - t
    emit({"bench": "train_throughput", "revision": revision, "mine": "moderate-1", "trucks": trucks,
          "n_envs": cfg.n_envs, "steps": steps, "rollout_s": round(rollout_s, 3), "env_s": round(timer.seconds, 3),
          "overhead_ms_per_step": round((rollout_s - timer.seconds) / steps * 1000, 4),
          "updates": cfg.updates_per_round, "update_s": round(update_s, 3),
          "steps_per_s": round(steps / (rollout_s + update_s), 1)})


def update_case(repeat: int, revision: str) -> None:
    torch.set_num_threads(1)
    # the reference's update: one-step targets, the plain linear head (the defaults add TD(lambda) and the
    # site head; their cost is reported beside, as "defaults_ms"). The random batch has no prior features, so
    # both run without the residual prior (the default is "sptf"; the row says so, "prior": "none")
    cfg = LearnConfig(td_lambda=0.0, site_head=False, prior="none")
    n, obs, state, actions, steps, episodes = 5, 131, 100, 22, 100, 32
    rng = np.random.default_rng(0)
    buffer = EpisodeBuffer(256, steps, n, obs, state, actions, rng)
    for _ in range(episodes):
        buffer.insert(Episode(
            obs=rng.uniform(-1, 1, (steps + 1, n, obs)).astype(np.float32),
            state=rng.uniform(-1, 1, (steps + 1, state)).astype(np.float32),
            avail=(rng.random((steps + 1, n, actions)) < 0.5).astype(np.int8),
            actions=rng.integers(0, actions, (steps, n)), rewards=rng.normal(size=steps).astype(np.float32),
            terminated=np.zeros(steps, np.float32), dt=np.full(steps, 30.0, np.float32)))
    batch = buffer.sample(episodes)
    batch["avail"][..., 0] = 1
    ours, ref, defaults = [], [], []
    names = [f"f{i}" for i in range(obs)]
    sites = [f"S{i}" for i in range(7)]  # 7 sites x 3 routes + NOOP = 22 actions
    for i, site in enumerate(sites):
        for j, f in enumerate(("travel_time", "seen", "queue", "inbound", "busy", "wait")):
            names[6 * i + j] = f"{f}_{site}"
    sizes = EnvSpec(n_agents=n, obs_size=obs, state_size=state, n_actions=actions, sites=())
    named = replace(sizes, sites=tuple(sites), obs_features=tuple(names), k_routes=3)
    for _ in range(repeat):
        torch.manual_seed(0)
        learner = Learner(LearnConfig(prior="none"), named, torch.device("cpu"))
        t = time.perf_counter()
        learner.update(batch)
        defaults.append(time.perf_counter() - t)
        torch.manual_seed(0)
        learner = Learner(cfg, sizes, torch.device("cpu"))
        t = time.perf_counter()
        learner.update(batch)
        ours.append(time.perf_counter() - t)
        torch.manual_seed(0)
        learner = Learner(cfg, sizes, torch.device("cpu"))
        t = time.perf_counter()
        reference_update(learner, batch)
        ref.append(time.perf_counter() - t)
    mine_ms, ref_ms = 1000 * float(np.median(ours)), 1000 * float(np.median(ref))
    emit({"bench": "update_time", "revision": revision, "batch": f"{episodes} episodes x {steps} steps x {n} trucks",
          "hidden": cfg.hidden, "mixer_embed": cfg.mixer_embed, "ours_ms": round(mine_ms, 1),
          "reference_ms": round(ref_ms, 1), "speedup": round(ref_ms / mine_ms, 2),
          "defaults_ms": round(1000 * float(np.median(defaults)), 1), "prior": "none"})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--trucks", default="5,10,20", help="fleet sizes of the rollout rounds, comma separated")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    try:
        fleets = [int(t) for t in args.trucks.split(",")]
    except ValueError:
        parser.error(f"--trucks: {args.trucks!r} is not a comma-separated list of whole numbers; e.g. --trucks 5,10")
    if not fleets or min(fleets) < 1:
        parser.error(f"--trucks: {args.trucks!r}: give fleet sizes of at least 1, e.g. --trucks 5,10")
    revision = git_revision()
    update_case(args.repeat, revision)
    for trucks in fleets:
        rollout_case(trucks, revision)


if __name__ == "__main__":
    main()
