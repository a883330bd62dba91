"""Runs over policies, mines, test sets and seeds; result rows; summaries with confidence intervals."""

from pitfleet.experiments.evaluate import (
    EVAL_KEY,
    EvalTask,
    EvaluationInterrupted,
    evaluate,
    evaluation_grid,
    make_tasks,
    paired_difference,
    run_task,
    summarise,
    task_key,
)
from pitfleet.experiments.rows import RowFile, file_digest, grid_record
from pitfleet.experiments.stats import mean_ci
from pitfleet.experiments.workers import run_in_processes

__all__ = ["EVAL_KEY", "EvalTask", "EvaluationInterrupted", "RowFile", "evaluate", "evaluation_grid", "file_digest",
           "grid_record", "make_tasks", "mean_ci", "paired_difference", "run_in_processes", "run_task", "summarise",
           "task_key"]
