"""What one training update costs in time and memory: median wall time, minor page faults and resident memory.

simple-1 with 10 trucks (the default config: 512 MB replay, batches of 32 windows of 64 + 16 steps, site head),
one torch thread. One round of rollouts (8 two-hour episodes, epsilon 1) is recorded and inserted again and
again until the replay is full (``--fill``: its share), so the replay's pages are resident as in a long run;
then ``--updates`` updates run back to back after ``--warmup``, each timed (wall and CPU, user and system) with
its minor page faults (``getrusage``). Last, a last.pt-like checkpoint (learner and replay) is saved to a
temporary folder, as a training run does at each evaluation. Prints one JSON row: medians per update, the
resident memory after the fill and after the updates, the process's peak before the checkpoint and after it
(``ru_maxrss``) and the checkpoint's save time.

    python benchmarks/update_cost.py [--trucks 10] [--updates 40] [--warmup 5] [--fill 1.0]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import EpisodeBuffer, LearnConfig, Learner
from pitfleet.learn.checkpoint import save_checkpoint
from pitfleet.learn.runner import Runner
from pitfleet.mine import preset
from pitfleet.mine.routing import Router


def rss_mb() -> float:
    """Resident memory of this process now, MB (``/proc/self/statm``)."""
    with open("/proc/self/statm", encoding="ascii") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trucks", type=int, default=10)
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--fill", type=float, default=1.0, help="share of the replay to fill (0 to 1)")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    torch.set_num_threads(1)
    cfg = LearnConfig()
    mine = preset("simple", 1).with_fleet_size(args.trucks)
    router = Router(mine)
    settings = cfg.env_config(hours=cfg.hours, episode_limit=None)
    probe = MineDispatchEnv(mine, settings, router)
    learner = Learner(cfg, probe.spec, torch.device("cpu"))
    rng = np.random.default_rng(0)
    runner = Runner(cfg, learner.agent, lambda s, t: MineDispatchEnv(mine, settings, router), torch.device("cpu"))
    results = runner.run(list(range(cfg.n_envs)), [None] * cfg.n_envs, 1.0, rng)
    limit = 2 * max(r.steps for r in results)
    buffer = EpisodeBuffer(cfg.buffer_mb, limit, probe.n_agents, probe.obs_size, probe.state_size, probe.n_actions,
                           np.random.default_rng(1))
    stored = max(1, int(args.fill * buffer.capacity))
    for i in range(stored):
        buffer.insert(results[i % len(results)].episode)
    filled_rss = rss_mb()
    wall, user, system, faults = [], [], [], []
    for i in range(args.warmup + args.updates):
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        learner.update(buffer.sample(cfg.batch_size, cfg.window, cfg.burn_in))
        t1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
        if i >= args.warmup:
            wall.append(t1 - t0)
            user.append(r1.ru_utime - r0.ru_utime)
            system.append(r1.ru_stime - r0.ru_stime)
            faults.append(r1.ru_minflt - r0.ru_minflt)
    after_rss, update_peak = rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with tempfile.TemporaryDirectory() as folder:
        t0 = time.perf_counter()
        save_checkpoint({"learner": learner.state_dict(), "buffer": buffer.state_dict()}, Path(folder) / "last.pt")
        save_s = time.perf_counter() - t0
    emit({"bench": "update_cost", "revision": git_revision(), "mine": "simple-1", "trucks": args.trucks,
          "obs": probe.obs_size, "state": probe.state_size, "actions": probe.n_actions,
          "batch": f"{cfg.batch_size} x ({cfg.window} + {cfg.burn_in}) steps", "buffer_mb": cfg.buffer_mb,
          "replay_episodes": f"{stored}/{buffer.capacity}", "updates": args.updates,
          "update_ms": round(1000 * statistics.median(wall), 1),
          "user_ms": round(1000 * statistics.median(user), 1), "system_ms": round(1000 * statistics.median(system), 1),
          "minor_faults": int(statistics.median(faults)), "rss_filled_mb": round(filled_rss),
          "rss_after_updates_mb": round(after_rss), "peak_updates_mb": round(update_peak),
          "peak_with_checkpoint_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
          "checkpoint_s": round(save_s, 2)})


if __name__ == "__main__":
    main()
