"""Multi-agent value-based learners (QMIX, VDN, independent DQN) in PyTorch: networks, replay, updates,
rollouts, training runs, checkpoints and trained policies. Imports torch; nothing in sim/env/dispatch does."""

from pitfleet.learn.buffer import Episode, EpisodeBuffer
from pitfleet.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pitfleet.learn.config import ALGOS, RECIPES, LearnConfig, config_from_dict, load_config, recipe_config
from pitfleet.learn.learner import Learner, select_actions
from pitfleet.learn.networks import AgentNetwork, QMixer, VDNMixer, masked_argmax
from pitfleet.learn.policy import LearnedPolicy
from pitfleet.learn.targets import td_lambda_targets
from pitfleet.learn.train import TrainResult, train

__all__ = [
    "ALGOS",
    "RECIPES",
    "AgentNetwork",
    "CheckpointError",
    "Episode",
    "EpisodeBuffer",
    "LearnConfig",
    "LearnedPolicy",
    "Learner",
    "QMixer",
    "TrainResult",
    "VDNMixer",
    "config_from_dict",
    "load_checkpoint",
    "load_config",
    "masked_argmax",
    "recipe_config",
    "save_checkpoint",
    "select_actions",
    "td_lambda_targets",
    "train",
]
