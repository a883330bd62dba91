"""The first-come-first-served wait estimate shared by the ``sptf`` family of dispatchers and the env's
``wait_S`` observation features."""

from __future__ import annotations

import heapq
from collections.abc import Sequence

import numpy as np


def bay_free_times(now: float, service_s: float, bays: int, in_service: int,
                   ahead: Sequence[float] | np.ndarray) -> np.ndarray:
    """Earliest free bay after each of the trucks ahead is served, in arrival order.

    Trucks in service free their bay after half a nominal service on average; each truck ahead (arrival times,
    sorted) takes the first bay free at or after its arrival for ``service_s``.

    Returns:
        ``free`` with ``len(ahead) + 1`` entries: a truck arriving at ``a`` behind the first ``k`` trucks
        ahead waits ``max(0, free[k] - a)``.
    """
    busy = min(in_service, bays)
    free = [now + 0.5 * service_s] * busy + [now] * (bays - busy)
    heapq.heapify(free)
    out = np.empty(len(ahead) + 1)
    out[0] = free[0]
    for k, t in enumerate(ahead):
        start = max(heapq.heappop(free), t)
        heapq.heappush(free, start + service_s)
        out[k + 1] = free[0]
    return out
