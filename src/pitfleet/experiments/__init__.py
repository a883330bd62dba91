"""Runs over policies, mines, test sets and seeds; result rows; summaries with confidence intervals."""

from pitfleet.experiments.evaluate import EvalTask, evaluate, make_tasks, paired_difference, run_task, summarise
from pitfleet.experiments.stats import mean_ci

__all__ = ["EvalTask", "evaluate", "make_tasks", "mean_ci", "paired_difference", "run_task", "summarise"]
