"""``Runner.evaluate``: a shift played again from the last evaluation's trace is the shift the suggesting
dispatcher gives, without asking the dispatcher; an action that leaves the trace plays the shift anew."""

from dataclasses import replace

import numpy as np
import torch

from pitfleet.dispatch import make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import LearnConfig, Learner
from pitfleet.learn.runner import EpisodeResult, Runner, ShiftTrace
from pitfleet.mine import preset

CFG = LearnConfig(prior="suggest", suggest="auction", prior_beta=1.0, hidden=16, site_head_width=8, mixer_embed=8,
                  seed=3)
HOURS = 0.5


class Counting:
    """``auction``, counting the calls it answers."""

    def __init__(self) -> None:
        self.inner = make_dispatcher("auction")
        self.name = self.inner.name
        self.calls = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.inner.reset(rng)

    def decide(self, view, trucks):
        self.calls += 1
        return self.inner.decide(view, trucks)


def runner_for(cfg: LearnConfig, learner: Learner | None = None) -> tuple[Runner, list[Counting], Learner]:
    """A runner whose envs (one per slot) ask a counting ``auction``, and its learner."""
    mine = preset("simple", 7)
    dispatchers: list[Counting] = []

    def make_env(slot: int, test_set: int | None) -> MineDispatchEnv:
        dispatchers.append(Counting())
        return MineDispatchEnv(mine, cfg.env_config(hours=HOURS), suggest=dispatchers[-1])

    probe = MineDispatchEnv(mine, cfg.env_config(hours=HOURS), suggest=make_dispatcher("auction"))
    learner = learner or Learner(cfg, probe.spec, torch.device("cpu"))
    return Runner(cfg, learner.agent, make_env, torch.device("cpu")), dispatchers, learner


def same(a: list[EpisodeResult], b: list[EpisodeResult]) -> bool:
    return [(r.tons, r.ret, r.steps, r.invalid) for r in a] == [(r.tons, r.ret, r.steps, r.invalid) for r in b]


def plain(cfg: LearnConfig, learner: Learner, seeds: list[int]) -> list[EpisodeResult]:
    """The shifts played the ordinary way, on new envs and dispatchers."""
    runner, _, _ = runner_for(cfg, learner)
    return runner.run(seeds, [None] * len(seeds), 0.0, np.random.default_rng(0), record=False)


def test_a_replayed_evaluation_is_the_simulated_one_and_asks_no_dispatcher():
    seeds = [0, 1, 2]
    runner, dispatchers, learner = runner_for(CFG)
    traces: dict[tuple[int, int | None], ShiftTrace] = {}
    first = runner.evaluate(seeds, [None] * 3, traces)
    assert (runner.simulated, runner.replayed) == (3, 0)
    assert sorted(traces) == [(0, None), (1, None), (2, None)]
    assert same(first, plain(CFG, learner, seeds))
    asked = sum(d.calls for d in dispatchers)
    assert asked > 0 and all(traces[(s, None)].actions.shape[0] == r.steps for s, r in zip(seeds, first, strict=True))
    second = runner.evaluate(seeds, [None] * 3, traces)
    assert (runner.simulated, runner.replayed) == (3, 3)
    assert sum(d.calls for d in dispatchers) == asked  # nothing asked of the dispatchers
    assert same(second, first)


def test_a_policy_that_leaves_the_trace_is_played_anew_and_its_trace_kept():
    seeds = [0, 1]
    runner, dispatchers, learner = runner_for(CFG)
    traces: dict[tuple[int, int | None], ShiftTrace] = {}
    before = runner.evaluate(seeds, [None, None], traces)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():  # a correction far larger than the prior's gaps: the actions leave the prior's
        for p in learner.agent.parameters():
            p.add_(torch.randn(p.shape, generator=generator) * 3.0)
    after = runner.evaluate(seeds, [None, None], traces)
    assert runner.simulated == 4 and runner.replayed == 0
    assert same(after, plain(CFG, learner, seeds))
    assert not same(after, before)
    asked = sum(d.calls for d in dispatchers)
    again = runner.evaluate(seeds, [None, None], traces)  # the new traces are the moved policy's
    assert (runner.replayed, sum(d.calls for d in dispatchers)) == (2, asked)
    assert same(again, after)


def test_a_gate_that_keeps_the_prior_replays_the_prior_and_one_that_moves_is_simulated():
    """The same network at another gate (what the gate selection evaluates): a wide gate acts as the
    prior, so a trace of the prior replays; gate 0 with a moved correction leaves it."""
    seeds = [0]
    runner, _, learner = runner_for(CFG)
    traces: dict[tuple[int, int | None], ShiftTrace] = {}
    prior = runner.evaluate(seeds, [None], traces)
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in learner.agent.parameters():
            p.add_(torch.randn(p.shape, generator=generator) * 3.0)
    runner.cfg = replace(CFG, prior_gate=1000.0)
    assert same(runner.evaluate(seeds, [None], traces), prior) and runner.replayed == 1
    runner.cfg = CFG
    moved = runner.evaluate(seeds, [None], traces)
    assert runner.simulated == 2 and same(moved, plain(CFG, learner, seeds))


def test_without_a_suggesting_dispatcher_evaluate_is_run():
    cfg = LearnConfig(prior="sptf", hidden=16, site_head_width=8, mixer_embed=8, seed=3)
    mine = preset("simple", 7)
    probe = MineDispatchEnv(mine, cfg.env_config(hours=HOURS))
    learner = Learner(cfg, probe.spec, torch.device("cpu"))
    runner = Runner(cfg, learner.agent, lambda s, t: MineDispatchEnv(mine, cfg.env_config(hours=HOURS)),
                    torch.device("cpu"))
    traces: dict[tuple[int, int | None], ShiftTrace] = {}
    out = runner.evaluate([0, 1], [None, None], traces)
    assert traces == {} and (runner.simulated, runner.replayed) == (2, 0)
    assert same(out, runner.run([0, 1], [None, None], 0.0, np.random.default_rng(0), record=False))


def test_a_suggestion_prior_run_replays_its_evaluations_and_its_best_eval_is_the_prior(tmp_path):
    """In training, each evaluation after the first replays the shifts on which the policy still acts as its
    prior; best.pt's recorded tons are what the checkpoint delivers when simulated anew."""
    from pitfleet.learn import LearnedPolicy, train
    from pitfleet.learn.checkpoint import load_checkpoint

    lines: list[str] = []
    cfg = replace(CFG, steps=300, hours=0.3, n_envs=2, batch_size=4, updates_per_round=2, hypernet_embed=16,
                  eval_every=100, eval_seeds=(0, 1), eval_hours=0.3, buffer_mb=8, target_interval=2,
                  prior_candidates=(), gate_candidates=(1000.0,))
    train(cfg, {1: preset("simple", 1)}, tmp_path / "r", progress=False, log=lines.append, train_sets=[1],
          eval_mines={7: preset("simple", 7)}, make_suggester=lambda: make_dispatcher("auction"))
    replays = [line for line in lines if line.startswith("evaluations:")]
    assert replays and "shifts replayed" in replays[0], lines
    best = tmp_path / "r" / "checkpoints" / "best.pt"
    data = load_checkpoint(best)
    policy = LearnedPolicy.load(best)
    tons = [policy.run_episode(policy.make_env(preset("simple", 7), hours=0.3,
                                               suggester=make_dispatcher("auction")), seed).tons_delivered
            for seed in (0, 1)]
    selection = data["gate_selection"]
    assert float(np.mean(tons)) == selection["tons"][selection["gates"].index(selection["chosen"])]


def test_traces_are_bounded(monkeypatch):
    """Past the bound on traced shifts the evaluation is played the ordinary way and keeps no trace."""
    from pitfleet.learn import runner as runner_module

    monkeypatch.setattr(runner_module, "MAX_TRACED_SHIFTS", 1)
    runner, _, learner = runner_for(CFG)
    traces: dict[tuple[int, int | None], ShiftTrace] = {}
    out = runner.evaluate([0, 1], [None, None], traces)
    assert traces == {} and (runner.simulated, runner.replayed) == (2, 0)
    assert same(out, plain(CFG, learner, [0, 1]))
