"""``Runner.evaluate``: a shift played again from the last evaluation's trace is the shift the suggesting
dispatcher gives, without asking the dispatcher; an action that leaves the trace plays the shift anew."""

from dataclasses import replace

import numpy as np
import torch

from pitfleet.dispatch import Auction, make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import LearnConfig, Learner
from pitfleet.learn.checkpoint import untrained_checkpoint
from pitfleet.learn.runner import EpisodeResult, Runner
from pitfleet.learn.traces import ShiftTrace, TraceStore, trace_name
from pitfleet.mine import preset

CFG = LearnConfig(prior="suggest", suggest="auction", prior_beta=1.0, hidden=16, site_head_width=8, mixer_embed=8,
                  seed=3)
HOURS = 0.5


class Counting(Auction):
    """``auction``, counting the calls it answers (a private count: a public attribute is a setting, which
    would name other traces as it grows)."""

    def __init__(self) -> None:
        self._calls = 0

    @property
    def calls(self) -> int:
        return self._calls

    def decide(self, view, trucks):
        self._calls += 1
        return super().decide(view, trucks)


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
    traces: dict[str, ShiftTrace] = {}
    first = runner.evaluate(seeds, [None] * 3, traces)
    assert (runner.simulated, runner.replayed) == (3, 0)
    env = runner.env(0, None)
    assert sorted(traces) == sorted(trace_name(env, s) for s in seeds)
    assert same(first, plain(CFG, learner, seeds))
    asked = sum(d.calls for d in dispatchers)
    assert asked > 0 and all(traces[trace_name(env, s)].actions.shape[0] == r.steps
                             for s, r in zip(seeds, first, strict=True))
    second = runner.evaluate(seeds, [None] * 3, traces)
    assert (runner.simulated, runner.replayed) == (3, 3)
    assert sum(d.calls for d in dispatchers) == asked  # nothing asked of the dispatchers
    assert same(second, first)


def test_a_policy_that_leaves_the_trace_is_played_anew_and_its_trace_kept():
    seeds = [0, 1]
    runner, dispatchers, learner = runner_for(CFG)
    traces: dict[str, ShiftTrace] = {}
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
    traces: dict[str, ShiftTrace] = {}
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
    traces: dict[str, ShiftTrace] = {}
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
    traces: dict[str, ShiftTrace] = {}
    out = runner.evaluate([0, 1], [None, None], traces)
    assert traces == {} and (runner.simulated, runner.replayed) == (2, 0)
    assert same(out, plain(CFG, learner, [0, 1]))


def test_a_trace_store_folder_is_shared_by_runs_and_checkpoint_evaluations(tmp_path):
    """Traces written through a folder by one runner replay in another runner and in ``LearnedPolicy``'s
    ``run_episode`` (what a study's report evaluation uses), with the same KPIs as a shift played anew."""
    from pitfleet.learn import LearnedPolicy

    seeds = [0, 1]
    runner, _, learner = runner_for(CFG)
    runner.evaluate(seeds, [None, None], TraceStore(tmp_path / "traces"))
    assert len(list((tmp_path / "traces").glob("*.json"))) == 2
    other, others, _ = runner_for(CFG, learner)
    store = TraceStore(tmp_path / "traces")
    built = [other.env(i, None) for i in range(2)]  # an env asks its dispatcher once as it is built
    asked = sum(d.calls for d in others)
    other.evaluate(seeds, [None, None], store)
    assert other.replayed == 2 and sum(d.calls for d in others) == asked and len(built) == 2
    probe = runner.env(0, None)
    policy = LearnedPolicy({**untrained_checkpoint(CFG, probe, hours=HOURS), "learner": learner.state_dict()},
                           "untrained")
    mine = preset("simple", 7)
    counting = Counting()
    env = policy.make_env(mine, HOURS, counting)
    asked = counting.calls
    store = TraceStore(tmp_path / "traces")
    played = [policy.run_episode(env, s, store) for s in seeds]  # its env settings differ (reward, limit):
    assert (policy.replayed, policy.simulated) == (0, 2)  # its own traces
    asked = counting.calls
    replayed = [policy.run_episode(env, s, TraceStore(tmp_path / "traces")) for s in seeds]
    fresh = [policy.run_episode(policy.make_env(mine, HOURS, make_dispatcher("auction")), s) for s in seeds]
    assert (policy.replayed, policy.simulated, counting.calls) == (2, 4, asked)
    assert [r.to_dict() for r in replayed] == [r.to_dict() for r in fresh] == [r.to_dict() for r in played]


def test_a_trace_of_another_mine_or_dispatcher_setting_is_not_used(tmp_path):
    """A trace is named by the mine, the env settings and the dispatcher's settings: changing any of them
    names another trace."""
    from pitfleet.dispatch import Rollout

    mine = preset("simple", 7)
    env = MineDispatchEnv(mine, CFG.env_config(hours=HOURS), suggest=make_dispatcher("auction"))
    names = {trace_name(env, 0)}
    names.add(trace_name(env, 1))
    names.add(trace_name(MineDispatchEnv(preset("simple", 8), CFG.env_config(hours=HOURS),
                                         suggest=make_dispatcher("auction")), 0))
    names.add(trace_name(MineDispatchEnv(mine, CFG.env_config(hours=HOURS + 0.5),
                                         suggest=make_dispatcher("auction")), 0))
    names.add(trace_name(MineDispatchEnv(mine, CFG.env_config(hours=HOURS), suggest=Rollout()), 0))
    names.add(trace_name(MineDispatchEnv(mine, CFG.env_config(hours=HOURS), suggest=Rollout(horizon_min=5.0)), 0))
    names.add(trace_name(MineDispatchEnv(mine, CFG.env_config(hours=HOURS), suggest=Rollout(base="auction")), 0))
    assert len(names) == 7


def test_a_lookaheads_failed_forks_do_not_rename_its_traces():
    """``fallbacks`` and ``last_error`` are a shift's state, not settings: a rollout whose fork failed on one
    shift names the next shift's trace as a fresh one does."""
    from pitfleet.dispatch import Rollout

    mine = preset("simple", 7)
    used = Rollout()
    used._fallbacks, used._last_error = 3, "ValueError: no fork today"
    assert used.fallbacks == 3
    fresh_env = MineDispatchEnv(mine, CFG.env_config(hours=HOURS), suggest=Rollout())
    used_env = MineDispatchEnv(mine, CFG.env_config(hours=HOURS), suggest=used)
    assert trace_name(used_env, 0) == trace_name(fresh_env, 0)


def test_a_corrupt_or_foreign_trace_file_reads_as_missing_and_the_shift_is_played(tmp_path):
    seeds = [0]
    runner, _, learner = runner_for(CFG)
    store = TraceStore(tmp_path / "traces")
    first = runner.evaluate(seeds, [None], store)
    (path,) = (tmp_path / "traces").glob("*.json")
    good = path.read_text()
    for bad in ("{not json", '{"format": "pickle"}', good.replace('"name":"', '"name":"x'), "[1, 2]",
                good.replace('"actions":[[', '"actions":[["__import__"],[')):
        path.write_text(bad)
        again, _, _ = runner_for(CFG, learner)
        assert same(again.evaluate(seeds, [None], TraceStore(tmp_path / "traces")), first)
        assert (again.replayed, again.simulated) == (0, 1)
        assert ShiftTrace.from_json(path.read_text(), path.stem) is not None  # rewritten by the played shift


def test_a_checkpoint_that_leaves_a_trace_is_played_anew_in_run_episode(tmp_path):
    from pitfleet.learn import LearnedPolicy

    runner, _, learner = runner_for(CFG)
    data = {**untrained_checkpoint(CFG, runner.env(0, None), hours=HOURS), "learner": learner.state_dict()}
    mine, store = preset("simple", 7), TraceStore(tmp_path / "traces")
    prior = LearnedPolicy(data, "untrained")
    first = prior.run_episode(prior.make_env(mine, HOURS, make_dispatcher("auction")), 0, store)
    generator = torch.Generator().manual_seed(0)
    agent = {k: v + 3.0 * torch.randn(v.shape, generator=generator) if v.is_floating_point() else v
             for k, v in data["learner"]["agent"].items()}
    moved = LearnedPolicy({**data, "learner": {**data["learner"], "agent": agent}}, "moved")
    got = moved.run_episode(moved.make_env(mine, HOURS, make_dispatcher("auction")), 0, store)
    fresh = moved.run_episode(moved.make_env(mine, HOURS, make_dispatcher("auction")), 0)
    assert (moved.replayed, moved.simulated) == (0, 2)
    assert got.to_dict() == fresh.to_dict() and got.tons_delivered != first.tons_delivered
    again = moved.run_episode(moved.make_env(mine, HOURS, make_dispatcher("auction")), 0, store)
    assert moved.replayed == 1 and again.to_dict() == fresh.to_dict()


def test_a_replayed_rollout_shift_is_the_shift_rollout_gives():
    """``rollout`` forks the running shift to decide: replaying its answers without forking must leave the
    shift as it was with them (nothing of the live shift is consumed by the forks)."""
    from pitfleet.dispatch import Rollout

    cfg = replace(CFG, suggest="rollout")
    mine = preset("moderate", 7).with_fleet_size(6)

    def make_env(slot: int, test_set: int | None) -> MineDispatchEnv:
        return MineDispatchEnv(mine, cfg.env_config(hours=HOURS), suggest=Rollout())

    learner = Learner(cfg, make_env(0, None).spec, torch.device("cpu"))
    runner = Runner(cfg, learner.agent, make_env, torch.device("cpu"))
    traces: dict[str, ShiftTrace] = {}
    played = runner.evaluate([1], [None], traces)
    replayed = runner.evaluate([1], [None], traces)
    assert runner.replayed == 1 and same(replayed, played)
    fresh = Runner(cfg, learner.agent, make_env, torch.device("cpu")).run([1], [None], 0.0, np.random.default_rng(0),
                                                                         record=False)
    assert same(fresh, played)
