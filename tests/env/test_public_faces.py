"""env and learn talk to the simulator through its public faces: one EnvSpec, the view, one Dispatcher protocol."""

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import pitfleet
from pitfleet.dispatch import make_dispatcher
from pitfleet.env import DispatcherPolicy, EnvConfig, EnvSpec, MineDispatchEnv
from pitfleet.mine import preset
from pitfleet.sim import SimView

SRC = Path(pitfleet.__file__).parent


def _private_reads_and_dispatch_imports(package: str) -> list[str]:
    """``obj._name`` on anything but ``self``/``cls``, and imports of ``pitfleet.dispatch``, in a package."""
    found = []
    for path in sorted((SRC / package).glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__") \
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                found.append(f"{package}/{path.name}:{node.lineno} reads {ast.unparse(node)}")
            modules = ([node.module or ""] if isinstance(node, ast.ImportFrom)
                       else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            found += [f"{package}/{path.name}:{node.lineno} imports {m}" for m in modules
                      if m.startswith("pitfleet.dispatch")]
    return found


@pytest.mark.parametrize("package", ["env", "learn"])
def test_env_and_learn_read_no_private_attribute_of_another_object_and_import_no_dispatch(package):
    assert _private_reads_and_dispatch_imports(package) == []


def test_env_spec_is_the_envs_shape():
    env = MineDispatchEnv(preset("simple", 2), EnvConfig(hours=0.3))
    spec = env.spec
    assert (spec.n_agents, spec.obs_size, spec.state_size, spec.n_actions) == (
        env.n_agents, env.obs_size, env.state_size, env.n_actions)
    assert spec.sites == tuple(env.sites) and spec.obs_features == tuple(env.obs_feature_names())
    assert spec.k_routes == env.config.k_routes and len(spec.obs_features) == spec.obs_size
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.obs_size = 1  # type: ignore[misc]
    grid = MineDispatchEnv(preset("simple", 2), EnvConfig(hours=0.3, mode="grid"))
    assert grid.spec.k_routes == 0 and grid.spec.n_actions == 5


def test_env_spec_round_trips_through_plain_values_and_reads_the_old_spaces_dict():
    spec = MineDispatchEnv(preset("simple", 2), EnvConfig(hours=0.3)).spec
    plain = spec.to_dict()
    assert isinstance(plain["sites"], list) and isinstance(plain["obs_features"], list)
    assert all(isinstance(v, int | str | list | type(None)) for v in plain.values())
    assert EnvSpec.from_dict(plain) == spec
    # what checkpoints held before: the same keys; the oldest lack obs_features and k_routes
    old = {"n_agents": spec.n_agents, "obs_size": spec.obs_size, "state_size": spec.state_size,
           "n_actions": spec.n_actions, "sites": list(spec.sites)}
    oldest = EnvSpec.from_dict(old)
    assert oldest.obs_features is None and oldest.k_routes is None and oldest.sites == spec.sites
    assert oldest.differences(spec) == []
    assert spec.differences(dataclasses.replace(spec, n_agents=9, sites=("A",))) == [
        ("n_agents", spec.n_agents, 9), ("sites", list(spec.sites), ["A"])]
    assert EnvSpec.from_dict({**old, "n_agents": np.int64(3)}).n_agents == 3
    with pytest.raises(KeyError, match="state_size"):
        EnvSpec.from_dict({k: v for k, v in old.items() if k != "state_size"})
    for bad in ({"sites": "ABC"}, {"sites": [1, 2]}, {"obs_size": -1}, {"n_actions": 2.5}, {"k_routes": True}):
        with pytest.raises(ValueError):
            EnvSpec.from_dict({**old, **bad})


def test_the_env_gives_a_dispatcher_its_view_and_seed():
    env = MineDispatchEnv(preset("moderate", 1), EnvConfig(hours=0.3))
    view = env.view
    assert isinstance(view, SimView) and view.time_s == env.engine.now and view is env.view
    env.reset(3)
    assert env.view is not view  # a new shift, a new view
    same = np.random.default_rng(env.policy_seed).random(3)
    assert np.array_equal(np.random.default_rng(env.engine.policy_seed).random(3), same)
    policy = DispatcherPolicy(make_dispatcher("greedy"))
    policy.reset(env)
    env.reset(4)
    with pytest.raises(ValueError, match="reset"):
        policy.actions(env)
    env.close()
    with pytest.raises(ValueError, match="closed"):
        _ = env.view


def test_one_dispatcher_protocol_in_sim_that_dispatch_re_exports():
    from pitfleet import dispatch, sim
    from pitfleet.dispatch import base

    assert dispatch.Dispatcher is sim.Dispatcher is base.Dispatcher
    assert isinstance(make_dispatcher("lp_dispatch"), sim.Dispatcher)
