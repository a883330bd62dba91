"""The mines a training run trains and evaluates on, built the same way for ``train`` and ``gmm sweep``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pitfleet.mine.model import Mine


def training_mines(spec: str, train_sets: Sequence[int | None], eval_sets: Sequence[int | None],
                   trucks: int | None) -> tuple[dict[int | None, Mine], dict[int | None, Mine]]:
    """Training and evaluation mines by test set (None for a mine file), fleets rescaled to ``trucks``.

    Args:
        spec: a preset name or a mine file path.
        train_sets: the preset test sets to train on (``[None]`` for a mine file).
        eval_sets: the preset test sets to evaluate on (``[None]`` for a mine file).
        trucks: the fleet size every mine is rescaled to; None keeps each mine's fleet.

    Returns:
        ``(train mines, evaluation mines)``, each keyed by test set.
    """
    from pitfleet.mine import resolve_mine

    def build(test_set: int | None) -> Mine:
        mine = resolve_mine(spec, test_set)
        return mine.with_fleet_size(trucks) if trucks else mine

    return {t: build(t) for t in train_sets}, {t: build(t) for t in eval_sets}
