"""Learning sanity: on the two-shovel coordination toy every learner must beat ``random`` by a margin.

Slow (a short training run per learner); the margin and step count come from ``scripts/coordination.py``
runs recorded in docs/results/learning.md.
"""

from pathlib import Path

import numpy as np
import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.learn import LearnedPolicy, train
from pitfleet.learn.toy import coordination_config, coordination_mine
from pitfleet.sim import SimConfig, simulate

EVAL_SEEDS = range(1000, 1010)
MARGIN = 1.08  # 8% more tons per hour than random (20k steps gave +14% to +18%, 9 runs)
STEPS = 20_000


@pytest.fixture(scope="module")
def random_tons():
    mine = coordination_mine(2)
    return float(np.mean([simulate(mine, make_dispatcher("random"), SimConfig(hours=1, seed=s)).tons_delivered
                          for s in EVAL_SEEDS]))


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["qmix", "vdn", "dqn"])
def test_each_learner_beats_random_on_the_coordination_toy(tmp_path: Path, random_tons: float, algo: str):
    mine = coordination_mine(2)
    train(coordination_config(algo, seed=0, steps=STEPS), {None: mine}, tmp_path / "run", train_sets=[None],
          progress=False, log=lambda _: None)
    policy = LearnedPolicy.load(tmp_path / "run" / "checkpoints" / "best.pt")
    env = policy.make_env(mine, 1.0)
    tons = float(np.mean([policy.run_episode(env, s).tons_delivered for s in EVAL_SEEDS]))
    assert tons > MARGIN * random_tons, (algo, tons, random_tons)
