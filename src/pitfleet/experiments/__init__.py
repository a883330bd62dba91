"""Runs over policies, mines, test sets and seeds; result rows; summaries with confidence intervals."""

from pitfleet.experiments.evaluate import (
    EVAL_KEY,
    EvalTask,
    EvaluationInterrupted,
    evaluate,
    evaluate_policy,
    evaluation_grid,
    make_tasks,
    paired_difference,
    run_task,
    summarise,
    task_key,
)
from pitfleet.experiments.gmm_sweep import SweepResult, SweepRow, SweepRun, gmm_sweep, run_finished
from pitfleet.experiments.learning import (
    BUDGETS,
    RECIPES,
    StudyPlan,
    StudyReport,
    plan_study,
    run_study,
    study_report,
)
from pitfleet.experiments.policies import ResolvedPolicy, is_checkpoint, resolve_policy
from pitfleet.experiments.rows import RowFile, file_digest, grid_record
from pitfleet.experiments.stats import mean_ci
from pitfleet.experiments.training import training_mines
from pitfleet.experiments.workers import run_in_processes

__all__ = ["BUDGETS", "EVAL_KEY", "RECIPES", "EvalTask", "EvaluationInterrupted", "ResolvedPolicy", "RowFile",
           "StudyPlan", "StudyReport", "SweepResult", "SweepRow", "SweepRun", "evaluate", "evaluate_policy",
           "evaluation_grid", "file_digest", "gmm_sweep", "grid_record", "is_checkpoint", "make_tasks", "mean_ci",
           "paired_difference", "plan_study", "resolve_policy", "run_finished", "run_in_processes", "run_study",
           "run_task", "study_report", "summarise", "task_key", "training_mines"]
