"""One resolution of a policy name: a dispatcher, a checkpoint, a checkpoint with its suggester."""

from __future__ import annotations

import pytest

from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.experiments import is_checkpoint, resolve_policy, run_finished
from pitfleet.learn import LearnConfig


def test_a_dispatcher_name_resolves_and_runs_the_same_shift_as_simulate():
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import preset
    from pitfleet.sim import SimConfig, simulate

    policy = resolve_policy("nearest")  # an alias
    assert policy.learned is None and policy.suggester() is None
    mine = preset("simple", 1)
    ran = policy.run(mine, 0.2, 3)
    direct = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=0.2, seed=3))
    assert ran.to_json() == direct.to_json()


def test_unknown_names_and_missing_checkpoints_fail_before_any_work(tmp_path):
    with pytest.raises(ConfigError, match=r"^policy: unknown dispatcher 'nope'"):
        resolve_policy("nope")
    with pytest.raises(ConfigError, match=r"^teacher: unknown dispatcher 'nope'"):
        resolve_policy("nope", setting="teacher")
    with pytest.raises((PitfleetError, OSError)):
        resolve_policy(str(tmp_path / "missing.pt"))
    assert is_checkpoint("runs/a/best.PT") and not is_checkpoint("greedy")


def test_a_checkpoint_reading_an_unknown_suggester_is_refused():
    from pitfleet.learn import LearnedPolicy

    class Loaded(LearnedPolicy):  # a loaded checkpoint, without the file: what resolve_policy reads of it
        def __init__(self) -> None:
            self.suggest = "gone"
            self.source = "old.pt"

    with pytest.raises(PitfleetError, match=r"^policy: old.pt reads suggestions of an unknown dispatcher 'gone'"):
        resolve_policy(Loaded())


def test_a_run_without_checkpoint_or_metrics_is_not_finished(tmp_path):
    cfg = LearnConfig()
    assert not run_finished(tmp_path, cfg)
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.pt").write_bytes(b"")
    assert not run_finished(tmp_path, cfg)  # no metrics.csv
