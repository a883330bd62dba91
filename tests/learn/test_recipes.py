"""Named recipes: the defaults are pitfleet's recipe (the residual sptf prior), ``paper`` the plain networks."""

import pytest

from pitfleet.errors import ConfigError
from pitfleet.experiments import learning
from pitfleet.learn import RECIPES, LearnConfig, recipe_config
from pitfleet.learn.config import LEGACY_DEFAULTS, saved_config


def test_the_defaults_are_the_prior_recipe_and_paper_is_the_plain_network():
    default = LearnConfig()
    assert (default.prior, default.prior_beta, default.prior_margin) == ("sptf", 5.0, 1.0)
    assert recipe_config("pitfleet") == default
    paper = recipe_config("paper")
    assert paper.prior == "none" and paper.prior_margin == 0 and paper.env_config().prior_features == "none"
    assert (paper.eps_start, paper.eps_anneal_steps) == (1.0, 50_000)
    assert (default.eps_start, default.eps_anneal_steps) == (0.3, 10_000)
    assert default.env_config().prior_features == "sptf"
    # best.pt is picked on the training layouts and seeds the results never report
    assert default.eval_test_sets == (1, 2, 3, 4, 5, 6) and not set(default.eval_seeds) & set(range(10))
    with pytest.raises(ConfigError, match="recipe: unknown recipe 'fast'; use one of pitfleet, paper"):
        recipe_config("fast")


def test_the_studys_plain_recipes_are_the_paper_recipe():
    for name in ("qmix_plain", "gmm_qmix_plain"):
        settings = {k: v for k, v in learning.RECIPES[name].settings.items() if k != "algo"}
        assert settings == RECIPES["paper"]


def test_a_saved_config_from_before_the_new_defaults_keeps_its_meaning():
    old = saved_config({"algo": "qmix"})  # a run folder written before prior / eval defaults changed
    assert old.prior == "none" and old.eval_test_sets == tuple(range(7, 13)) and old.eval_seeds == (0, 1)
    assert LEGACY_DEFAULTS["prior_margin"] == 0.0


def test_a_misspelt_setting_suggests_the_closest_name():
    from pitfleet.learn import config_from_dict

    with pytest.raises(ConfigError, match="did you mean prior_teacher"):
        config_from_dict({"prior_teachr": "sptf"})
