"""GMM state encoder: torch posterior against scikit-learn, EM recovery, label matching, settings, checkpoints."""

import json

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture

from pitfleet.errors import ConfigError
from pitfleet.learn import gmm
from pitfleet.learn.gmm import COVARIANCE_TYPES, GMMParams, GMMPosterior, GMMSettings, fit_gmm, match_components

# (seed, D, K): D spans 1..6 and K spans 2..5 across the cases.
CASES = [(0, 1, 2), (1, 3, 5), (2, 6, 3), (3, 2, 4), (4, 5, 2)]

TRUE_MEANS = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0]])
TRUE_WEIGHTS = np.array([0.5, 0.3, 0.2])


def random_mixture_data(rng: np.random.Generator, n: int, d: int, k: int) -> np.ndarray:
    """Rows from a random mixture: random centres, random anisotropic spreads."""
    centres = rng.normal(scale=4.0, size=(k, d))
    scales = rng.uniform(0.5, 2.0, size=(k, d, d))
    labels = rng.integers(0, k, size=n)
    noise = rng.normal(size=(n, d))
    return centres[labels] + np.einsum("nd,nde->ne", noise, scales[labels])


def three_blobs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Rows from a well-separated 3-component mixture with known means and weights."""
    labels = rng.choice(3, size=n, p=TRUE_WEIGHTS)
    return TRUE_MEANS[labels] + rng.normal(scale=0.7, size=(n, 2))


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
@pytest.mark.parametrize(("seed", "d", "k"), CASES)
def test_posterior_matches_sklearn(covariance_type: str, seed: int, d: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    x = random_mixture_data(rng, 400, d, k)
    settings = GMMSettings(k=k, covariance_type=covariance_type, seed=seed)
    params = fit_gmm(x, settings)
    reference = GaussianMixture(n_components=k, covariance_type=covariance_type, reg_covar=settings.reg_covar,
                                max_iter=settings.max_iter, random_state=seed).fit(x)
    np.testing.assert_array_equal(params.means, reference.means_)

    # Fresh points, some far out where the posteriors are sharp, batched as (envs, trucks, D).
    query = random_mixture_data(rng, 60, d, k) * rng.uniform(0.5, 3.0, size=(60, 1))
    want = reference.predict_proba(query).reshape(4, 15, k)
    np.testing.assert_allclose(params.predict_proba(query).reshape(4, 15, k), want, rtol=0, atol=1e-12)

    got64 = GMMPosterior(params, dtype=torch.float64)(torch.from_numpy(query).reshape(4, 15, d))
    assert got64.dtype == torch.float64 and got64.shape == (4, 15, k)
    np.testing.assert_allclose(got64.numpy(), want, rtol=0, atol=1e-6)

    got32 = GMMPosterior(params, dtype=torch.float32)(torch.from_numpy(query).float().reshape(4, 15, d))
    assert got32.dtype == torch.float32
    np.testing.assert_allclose(got32.numpy(), want, rtol=0, atol=1e-4)


def test_dtype_follows_module_and_load_params_refreshes_in_place() -> None:
    rng = np.random.default_rng(5)
    x = random_mixture_data(rng, 300, 4, 3)
    first = fit_gmm(x, GMMSettings(k=3, seed=1))
    second = fit_gmm(random_mixture_data(rng, 300, 4, 3), GMMSettings(k=3, seed=2))
    query = rng.normal(scale=3.0, size=(7, 4))

    module = GMMPosterior(first).double()  # default dtype, then cast
    assert module(torch.from_numpy(query)).dtype == torch.float64
    buffers = {name: buf.data_ptr() for name, buf in module.named_buffers()}
    module.load_params(second)  # re-derives in float64 at the module's new dtype
    assert {name: buf.data_ptr() for name, buf in module.named_buffers()} == buffers
    np.testing.assert_allclose(module(torch.from_numpy(query)).numpy(), second.predict_proba(query), atol=1e-6)
    assert module.float()(torch.from_numpy(query).float()).dtype == torch.float32

    with pytest.raises(ValueError, match="K=3, D=4"):
        module.load_params(fit_gmm(x, GMMSettings(k=2)))
    with pytest.raises(ValueError, match="expected 4 features"):
        module(torch.zeros(2, 5))


def test_single_observation_and_state_dict() -> None:
    params = fit_gmm(three_blobs(np.random.default_rng(6), 300), GMMSettings(k=3))
    module = GMMPosterior(params, dtype=torch.float64)
    one = module(torch.tensor([8.0, 0.0], dtype=torch.float64))
    assert one.shape == (3,) and float(one.sum()) == pytest.approx(1.0)
    copy = GMMPosterior(fit_gmm(three_blobs(np.random.default_rng(7), 300), GMMSettings(k=3, seed=3)),
                        dtype=torch.float64)
    copy.load_state_dict(module.state_dict())
    x = torch.randn(5, 2, dtype=torch.float64) * 5
    assert torch.equal(copy(x), module(x))


def test_em_recovers_known_means() -> None:
    x = three_blobs(np.random.default_rng(11), 900)
    for covariance_type in COVARIANCE_TYPES:
        params = fit_gmm(x, GMMSettings(k=3, covariance_type=covariance_type))
        params = params.permute(match_components(TRUE_MEANS, params.means))
        np.testing.assert_allclose(params.means, TRUE_MEANS, atol=0.2)
        np.testing.assert_allclose(params.weights, TRUE_WEIGHTS, atol=0.05)


def test_match_components_finds_the_permutation() -> None:
    rng = np.random.default_rng(12)
    old = rng.normal(scale=5.0, size=(5, 3))
    perm = rng.permutation(5)
    new = old[perm] + rng.normal(scale=0.1, size=(5, 3))
    order = match_components(old, new)
    np.testing.assert_array_equal(perm[order], np.arange(5))  # new[order[j]] is a noisy old[j]
    np.testing.assert_array_equal(match_components(old, old), np.arange(5))
    with pytest.raises(ValueError, match="one shape"):
        match_components(old, new[:4])


def test_labels_stay_stable_across_refits() -> None:
    rng = np.random.default_rng(13)
    old = fit_gmm(three_blobs(rng, 600), GMMSettings(k=3, seed=0))
    fresh = three_blobs(rng, 600)

    # Cold refits with other seeds come back in arbitrary order; matching puts each mode back in its slot.
    for seed in range(1, 5):
        cold = fit_gmm(fresh, GMMSettings(k=3, seed=seed))
        np.testing.assert_allclose(cold.permute(match_components(old.means, cold.means)).means, old.means,
                                   atol=0.25)

    # Warm refits from a shuffled previous fit keep the shuffled labels.
    for perm in ([2, 0, 1], [1, 0, 2], [0, 2, 1]):
        previous = old.permute(perm)
        warm = fit_gmm(fresh, GMMSettings(k=3, seed=7), previous=previous)
        np.testing.assert_allclose(warm.means, previous.means, atol=0.25)
        np.testing.assert_allclose(warm.weights, previous.weights, atol=0.05)


def test_fit_gmm_matches_even_when_em_reorders(monkeypatch: pytest.MonkeyPatch) -> None:
    """A warm start usually keeps the order; fit_gmm must still re-order when EM hands components back swapped."""

    class Reversing(GaussianMixture):
        def fit(self, X, y=None):  # scikit-learn names the data X
            super().fit(X, y)
            for name in ("weights_", "means_", "covariances_", "precisions_cholesky_", "precisions_"):
                setattr(self, name, getattr(self, name)[::-1].copy())
            return self

    rng = np.random.default_rng(14)
    old = fit_gmm(three_blobs(rng, 600), GMMSettings(k=3))
    monkeypatch.setattr(gmm, "GaussianMixture", Reversing)
    warm = fit_gmm(three_blobs(rng, 600), GMMSettings(k=3), previous=old)
    np.testing.assert_allclose(warm.means, old.means, atol=0.25)


@pytest.mark.parametrize(("field", "value"), [
    ("k", 0), ("k", 2.5), ("k", True), ("covariance_type", "fulll"), ("reg_covar", -1.0),
    ("reg_covar", float("nan")), ("max_iter", 0), ("seed", -1),
])
def test_settings_errors_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=f"^gmm.{field}: ") as info:
        GMMSettings(**{field: value})  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


def test_fit_gmm_rejects_bad_observations() -> None:
    settings = GMMSettings(k=3)
    with pytest.raises(ConfigError, match="need at least K=3 finite observations"):
        fit_gmm(np.zeros((2, 4)), settings)
    x = three_blobs(np.random.default_rng(15), 50)
    x[4, 1] = np.nan
    with pytest.raises(ConfigError, match=r"need at least K=3 finite observations.*1 hold NaN"):
        fit_gmm(x, settings)
    with pytest.raises(ConfigError, match="2-D"):
        fit_gmm(np.zeros(10), settings)
    previous = fit_gmm(three_blobs(np.random.default_rng(16), 100), settings)
    with pytest.raises(ConfigError, match="refit without previous"):
        fit_gmm(three_blobs(np.random.default_rng(17), 100), GMMSettings(k=3, covariance_type="diag"), previous)


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_dict_round_trip_gives_identical_posteriors(covariance_type: str) -> None:
    rng = np.random.default_rng(18)
    params = fit_gmm(random_mixture_data(rng, 300, 3, 4), GMMSettings(k=4, covariance_type=covariance_type))
    back = GMMParams.from_dict(json.loads(json.dumps(params.to_dict())))
    for name in ("weights", "means", "precisions_cholesky", "covariances"):
        np.testing.assert_array_equal(getattr(back, name), getattr(params, name))
    x = torch.from_numpy(rng.normal(scale=4.0, size=(6, 3)))
    for dtype in (torch.float32, torch.float64):
        assert torch.equal(GMMPosterior(back, dtype=dtype)(x.to(dtype)), GMMPosterior(params, dtype=dtype)(x.to(dtype)))


def test_from_dict_rejects_bad_shapes() -> None:
    params = fit_gmm(three_blobs(np.random.default_rng(19), 200), GMMSettings(k=3))
    data = params.to_dict()
    with pytest.raises(ValueError, match=r"precisions_cholesky must have shape \(3, 2, 2\)"):
        GMMParams.from_dict({**data, "precisions_cholesky": data["precisions_cholesky"][:2]})
    with pytest.raises(ValueError, match=r"weights must have shape \(3,\)"):
        GMMParams.from_dict({**data, "weights": [1.0]})
    with pytest.raises(ValueError, match="missing covariances"):
        GMMParams.from_dict({key: value for key, value in data.items() if key != "covariances"})
    with pytest.raises(ValueError, match="covariance_type must be one of"):
        GMMParams.from_dict({**data, "covariance_type": "banded"})
    with pytest.raises(ValueError, match="not a numeric array"):
        GMMParams.from_dict({**data, "means": [[0.0, 1.0], [2.0]]})


def test_permute_moves_posteriors() -> None:
    params = fit_gmm(three_blobs(np.random.default_rng(20), 300), GMMSettings(k=3, covariance_type="tied"))
    x = torch.randn(4, 2, dtype=torch.float64) * 5
    base = GMMPosterior(params, dtype=torch.float64)(x)
    moved = GMMPosterior(params.permute([2, 0, 1]), dtype=torch.float64)(x)
    assert torch.allclose(moved, base[:, [2, 0, 1]], atol=1e-12)
    with pytest.raises(ValueError, match="permutation"):
        params.permute([0, 0, 1])


# --- the encoder and the qmix_gmm learner --------------------------------------------------------------------
def test_encoder_modes_give_the_documented_input_sizes() -> None:
    from pitfleet.learn.gmm import GMMEncoder

    obs_size, rest, k, embed = 20, 7, 3, 16
    for mode, want in (("posterior", embed + rest), ("posterior+raw", embed + obs_size + rest)):
        encoder = GMMEncoder(obs_size + rest, obs_size, [0, 3, 5], k, embed, mode)
        assert encoder.out_size == want
        out = encoder(torch.randn(4, 5, obs_size + rest))
        assert out.shape == (4, 5, want)
        # before the first fit every posterior is 1/K, so the embedding is the same for every input
        post = encoder.posterior(encoder.gmm_inputs(torch.randn(50, obs_size)))
        assert torch.allclose(post, torch.full_like(post, 1 / k))
    with pytest.raises(ConfigError, match="gmm_encoder"):
        GMMEncoder(10, 5, [0], 3, 4, "raw")


TINY_GMM = dict(steps=500, hours=0.3, n_envs=2, batch_size=4, updates_per_round=2, hidden=16, mixer_embed=8,
                eval_every=250, eval_seeds=(0,), eval_hours=0.3, eps_anneal_steps=300, buffer_mb=8,
                target_interval=2, algo="gmm_qmix", gmm_fit_after=400, gmm_refit_every=150, gmm_samples=1500)


def test_tiny_qmix_gmm_run_fits_refits_and_is_reproducible(tmp_path) -> None:
    from pitfleet.learn import LearnConfig, LearnedPolicy, train
    from pitfleet.learn.checkpoint import load_checkpoint
    from pitfleet.mine import preset

    cfg = LearnConfig(**TINY_GMM)
    assert cfg.algo == "qmix_gmm"
    mines, evals = {1: preset("simple", 1)}, {7: preset("simple", 7)}
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    a = train(cfg, mines, tmp_path / "a", **quiet)
    b = train(cfg, mines, tmp_path / "b", **quiet)
    assert a.losses == b.losses and np.isfinite(a.losses).all()
    data = load_checkpoint(tmp_path / "a" / "checkpoints" / "last.pt")
    history = data["gmm"]["history"]
    assert len(history) >= 2 and history[0]["samples"] >= 400
    assert all(np.isfinite(h["max_mean_shift"]) for h in history[1:])
    policy = LearnedPolicy.load(tmp_path / "a" / "checkpoints" / "last.pt")
    assert int(policy.agent.encoder.fitted) == len(history)
    saved = GMMParams.from_dict(data["gmm"]["params"])
    x = np.random.default_rng(0).uniform(-1, 1, size=(30, saved.d))
    got = policy.agent.encoder.posterior(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(got, saved.predict_proba(x), atol=1e-4)
    assert policy.run_episode(policy.make_env(preset("simple", 8), hours=0.3), 0).tons_delivered >= 0


def test_unknown_gmm_feature_is_a_one_line_error(tmp_path) -> None:
    from pitfleet.learn import LearnConfig, train
    from pitfleet.mine import preset

    cfg = LearnConfig(**{**TINY_GMM, "gmm_features": ("loaded", "speedd")})
    with pytest.raises(ConfigError, match="gmm_features: 'speedd'"):
        train(cfg, {1: preset("simple", 1)}, tmp_path / "r", train_sets=[1], progress=False, log=lambda _: None)


def test_fused_encoder_posterior_equals_sklearn() -> None:
    from pitfleet.learn.gmm import GMMEncoder

    rng = np.random.default_rng(5)
    obs_size, features = 12, [1, 4, 7, 10]
    obs = rng.uniform(-1, 1, size=(500, obs_size))
    for covariance_type in COVARIANCE_TYPES:
        params = fit_gmm(obs[:, features], GMMSettings(k=3, covariance_type=covariance_type))
        encoder = GMMEncoder(obs_size + 2, obs_size, features, 3, 8, covariance_type=covariance_type)
        encoder.load_params(params)
        got = encoder.posteriors(torch.as_tensor(obs[:50], dtype=torch.float32)).numpy()
        np.testing.assert_allclose(got, params.predict_proba(obs[:50, features]), atol=1e-4)
        encoder.double()
        encoder.load_params(params)
        got64 = encoder.posteriors(torch.as_tensor(obs[:50])).numpy()
        np.testing.assert_allclose(got64, params.predict_proba(obs[:50, features]), atol=1e-6)


@pytest.mark.parametrize("mode", ["posterior", "posterior+raw"])
def test_frozen_agent_acting_path_equals_the_training_path(mode: str) -> None:
    from pitfleet.learn.gmm import GMMEncoder
    from pitfleet.learn.networks import AgentNetwork

    rng = np.random.default_rng(3)
    obs_size, rest, features = 12, 5, [0, 2, 9]
    obs = rng.normal(size=(400, obs_size))
    torch.manual_seed(0)
    encoder = GMMEncoder(obs_size + rest, obs_size, features, 3, 8, mode)
    encoder.load_params(fit_gmm(obs[:, features], GMMSettings(k=3)))
    agent = AgentNetwork(obs_size + rest, 16, 6, encoder=encoder).eval()
    inputs = torch.as_tensor(np.hstack([obs[:10], rng.normal(size=(10, rest))]), dtype=torch.float32)
    h = torch.randn(10, 16)
    with torch.no_grad():
        q_slow, h_slow = agent(inputs, h)
        agent.freeze()
        q_fast, h_fast = agent(inputs, h)
        assert torch.allclose(q_slow, q_fast, atol=1e-5) and torch.allclose(h_slow, h_fast, atol=1e-5)
        # the fused path is frozen: new weights are not seen until freeze is called again
        agent.fc1.weight.add_(0.5)
        assert torch.allclose(agent(inputs, h)[0], q_fast)
        agent.thaw()
        assert not torch.allclose(agent(inputs, h)[0], q_fast, atol=1e-3)


def test_a_sweep_runs_the_prior_selections_shifts_once_for_all_its_runs(tmp_path, capsys) -> None:
    """Every run of a sweep chooses among the same candidates on the same grid: the shifts run once (with the
    default candidates' lookaheads they are minutes), each run is given their tons and makes the same choice."""
    from pitfleet.experiments import gmm_sweep
    from pitfleet.learn import LearnConfig
    from pitfleet.learn.checkpoint import load_checkpoint

    base = LearnConfig(**{**TINY_GMM, "steps": 60, "eval_every": 10**6, "gmm_fit_after": 40, "eval_test_sets": (7,),
                          "eval_hours": 0.2, "prior_candidates": ("sptf", "auction"), "gate_candidates": ()})
    gmm_sweep("simple", [2, 3], [0], tmp_path / "sw", base=base, trucks=3)
    out = capsys.readouterr().out
    assert out.count("choosing the prior: 2 dispatchers x 1 shifts") == 1, out
    assert out.count("prior selection on the evaluation grid (levels given): sptf ") == 2, out
    chosen = {load_checkpoint(tmp_path / "sw" / f"k{k}-seed0" / "checkpoints" / "last.pt")["config"]["prior"]
              for k in (2, 3)}
    assert len(chosen) == 1
