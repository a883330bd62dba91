"""The dispatcher protocol: what ``simulate``, the env's suggestions and the learners' teacher take.

It lives in ``sim`` (beside ``SimView`` and ``Decision``, what a dispatcher reads and returns) so that ``env``
and ``learn`` can name it without importing ``dispatch``; ``pitfleet.dispatch`` re-exports it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from pitfleet.sim.state import Decision
from pitfleet.sim.view import SimView


@runtime_checkable
class Dispatcher(Protocol):
    """Anything that decides where free trucks go.

    ``reset`` is called once per shift with the shift's policy generator (so a seeded shift is reproducible);
    ``decide`` gets the read-only view and the indices of the trucks that must decide now, and returns a
    Decision for each of them. An optional ``modes`` attribute names the simulation modes it decides in
    (default: ``("dispatch",)``).
    """

    name: str

    def reset(self, rng: np.random.Generator) -> None: ...

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]: ...
