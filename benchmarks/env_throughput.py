"""Env step overhead: decision steps per second through ``MineDispatchEnv`` against the raw simulator.

8-hour shift of the moderate preset at 10 and 50 trucks under a random policy, one core. Three timings per
fleet size, medians over --repeat runs:

- ``sim``: ``simulate`` with the random dispatcher (no env);
- ``env``: the same shift through the env core: the random dispatcher's decisions become actions
  (``DispatcherPolicy``), and every step computes masks, decodes actions and the reward;
- ``env_obs``: the same plus ``get_obs_array`` and ``get_state`` every step (what a learner pays).

Prints one JSON object per line; ``overhead`` is env wall time over sim wall time minus 1.

    python benchmarks/env_throughput.py [--repeat 5] [--hours 8]
"""

from __future__ import annotations

import argparse

from _common import add_json_option, emit, git_revision, median_time, use_json
from pitfleet.dispatch import make_dispatcher
from pitfleet.env import DispatcherPolicy, EnvConfig, MineDispatchEnv
from pitfleet.mine import preset
from pitfleet.mine.routing import Router
from pitfleet.sim import SimConfig, simulate


def env_episode(mine, hours: float, seed: int, observe: bool, router: Router | None = None) -> int:
    """The same shift as ``simulate(random)``: the random dispatcher's decisions, fed through the env."""
    env = MineDispatchEnv(mine, EnvConfig(hours=hours, decision_window_s=0.0, episode_limit=None),  # whole shift
                          router or Router(mine))
    env.reset(seed)
    policy = DispatcherPolicy(make_dispatcher("random"))
    policy.reset(env)
    steps = 0
    while True:
        env.get_avail_actions()
        if observe:
            env.get_obs_array()
            env.get_state()
        _, done, _, _ = env.step(policy.actions(env))
        steps += 1
        if done:
            assert env.invalid_actions == 0
            return steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--hours", type=float, default=8.0)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    revision = git_revision()
    for trucks in (10, 50):
        mine = preset("moderate", 1).with_fleet_size(trucks)
        for routes in ("cold", "warm"):
            # cold: a fresh router per run (routes computed during the shift, as in a one-off simulation);
            # warm: one router reused across runs (as in training, where episodes share the router).
            shared = Router(mine)
            simulate(mine, make_dispatcher("random"), SimConfig(hours=args.hours, seed=0), shared)
            env_episode(mine, args.hours, 0, False, shared)

            def router(shared=shared, mine=mine, routes=routes):
                return shared if routes == "warm" else Router(mine)

            sim_wall, _ = median_time(lambda m=mine, r=router: simulate(
                m, make_dispatcher("random"), SimConfig(hours=args.hours, seed=0), r()), args.repeat)
            env_wall, steps = median_time(lambda m=mine, r=router: env_episode(m, args.hours, 0, False, r()),
                                          args.repeat)
            obs_wall, _ = median_time(lambda m=mine, r=router: env_episode(m, args.hours, 0, True, r()),
                                      args.repeat)
            for name, wall in (("sim", sim_wall), ("env", env_wall), ("env_obs", obs_wall)):
                emit({"bench": "env_throughput", "revision": revision, "mine": "moderate-1", "trucks": trucks,
                      "hours": args.hours, "routes": routes, "path": name, "wall_s": round(wall, 4),
                      "decision_steps": steps, "steps_per_s": round(steps / wall),
                      "overhead": round(wall / sim_wall - 1.0, 3)})

if __name__ == "__main__":
    main()
