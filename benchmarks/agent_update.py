"""Update time of the GRU agent against the feed-forward one (``LearnConfig.agent``), back to back in one process.

For each cell (difficult-1 with 16 trucks, simple-1 with 10 by default): 8 random-action 2-hour episodes fill
one replay (``--episodes``), then the three update recipes below take turns, one update each per round, for
``--rounds`` rounds after a warm-up round, so a drift of the machine hits them alike. Each row: the median
and the mean milliseconds of one update, updates per second, and the windows' loss steps per second
(``batch_size x window``). The recipes (default networks otherwise: QMIX, site head, TD(lambda) 0.8, batch
32):

* ``gru``: the GRU agent on windows of 64 steps with 16 burn-in steps (the defaults);
* ``mlp-64``: the feed-forward agent on the same windows, no burn-in (it has no state to warm up);
* ``mlp-8``: the feed-forward agent on windows of 8 steps.

    python benchmarks/agent_update.py [--rounds 20] [--cells difficult:16,simple:10] [--prior sptf]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np
import torch

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import EpisodeBuffer, LearnConfig, Learner
from pitfleet.learn.runner import Runner
from pitfleet.mine import preset
from pitfleet.mine.routing import Router

RECIPES = {"gru": {"agent": "gru", "window": 64, "burn_in": 16},
           "mlp-64": {"agent": "mlp", "window": 64, "burn_in": 16},
           "mlp-8": {"agent": "mlp", "window": 8, "burn_in": 16}}
"""the recipes compared (``burn_in`` stays at its default: the mlp ignores it, as training does)"""


def cell(difficulty: str, trucks: int, rounds: int, episodes: int, prior: str, revision: str) -> None:
    """Fill a replay with random-action episodes, then time the recipes' updates interleaved."""
    base = LearnConfig(prior=prior)
    mine = preset(difficulty, 1).with_fleet_size(trucks)
    router = Router(mine)
    settings = base.env_config()
    probe = MineDispatchEnv(mine, settings, router)
    learner = Learner(base, probe.spec, torch.device("cpu"))
    runner = Runner(base, learner.agent, lambda s, t: MineDispatchEnv(mine, settings, router), torch.device("cpu"))
    results = runner.run(list(range(episodes)), [None] * episodes, 1.0, np.random.default_rng(0))
    limit = max(r.steps for r in results)
    buffer = EpisodeBuffer(4096, limit, probe.n_agents, probe.obs_size, probe.state_size, probe.n_actions,
                           np.random.default_rng(0))
    for r in results:
        buffer.insert(r.episode)
    configs = {name: replace(base, **values) for name, values in RECIPES.items()}
    learners = {}
    for name, cfg in configs.items():
        torch.manual_seed(0)
        learners[name] = Learner(cfg, probe.spec, torch.device("cpu"))
    times: dict[str, list[float]] = {name: [] for name in configs}
    for round_ in range(rounds + 1):
        for name, cfg in configs.items():
            batch = buffer.sample(cfg.batch_size, cfg.window, cfg.burn_in_steps)
            start = time.perf_counter()
            learners[name].update(batch)
            if round_:  # the first round warms up allocations and caches
                times[name].append(time.perf_counter() - start)
    gru_ms = 1000 * statistics.median(times["gru"])
    for name, cfg in configs.items():
        median_ms = 1000 * statistics.median(times[name])
        emit({"bench": "agent_update", "revision": revision, "mine": f"{difficulty}-1", "trucks": trucks,
              "prior": prior, "recipe": name, "agent": cfg.agent, "window": cfg.window,
              "burn_in": cfg.burn_in_steps, "batch_size": cfg.batch_size, "stored_steps": int(buffer.lengths.sum()),
              "rounds": rounds, "median_ms": round(median_ms, 2),
              "mean_ms": round(1000 * statistics.fmean(times[name]), 2),
              "updates_per_s": round(1000 / median_ms, 2),
              "loss_steps_per_s": round(cfg.batch_size * cfg.window * 1000 / median_ms),
              "speedup_vs_gru": round(gru_ms / median_ms, 2)})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20, help="timed updates per recipe (default 20)")
    parser.add_argument("--episodes", type=int, default=8, help="episodes in the replay (default 8)")
    parser.add_argument("--cells", default="difficult:16,simple:10", help="difficulty:trucks, comma separated")
    parser.add_argument("--prior", default="none", choices=("none", "sptf"), help="LearnConfig.prior")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    torch.set_num_threads(1)
    revision = git_revision()
    for item in args.cells.split(","):
        difficulty, trucks = item.split(":")
        cell(difficulty, int(trucks), args.rounds, args.episodes, args.prior, revision)


if __name__ == "__main__":
    main()
