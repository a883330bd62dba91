"""Prometheus text metrics: request counts, a latency histogram, decisions by source, shed requests."""

from __future__ import annotations

import bisect
from collections import Counter

BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class Metrics:
    """Counters kept in memory (they restart with the service)."""

    def __init__(self) -> None:
        self.requests: Counter[tuple[str, str, int]] = Counter()
        self._buckets: dict[str, list[int]] = {}
        self._sum: dict[str, float] = {}
        self._count: Counter[str] = Counter()
        self.decisions: Counter[str] = Counter()
        self.fallbacks: Counter[str] = Counter()
        self.shed = 0
        self.shed_by: Counter[str] = Counter()
        self.loop_lag_s = 0.0
        """how late the event loop ran at its last check"""
        self.loop_lag_max_s = 0.0
        self.events = 0
        self.duplicates = 0

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        """Count one answered request and its latency."""
        self.requests[(method, route, status)] += 1
        buckets = self._buckets.setdefault(route, [0] * (len(BUCKETS_S) + 1))
        buckets[bisect.bisect_left(BUCKETS_S, seconds)] += 1
        self._sum[route] = self._sum.get(route, 0.0) + seconds
        self._count[route] += 1

    def shed_one(self, reason: str) -> None:
        """Count one request refused for load (``inflight``, ``late`` or ``lock``)."""
        self.shed += 1
        self.shed_by[reason] += 1

    def loop_lag(self, seconds: float) -> None:
        """Record how late the event loop ran."""
        self.loop_lag_s = seconds
        if seconds > self.loop_lag_max_s:
            self.loop_lag_max_s = seconds

    def text(self) -> str:
        """The exposition text."""
        lines = ["# HELP pitfleet_requests_total Requests answered, by method, route and status.",
                 "# TYPE pitfleet_requests_total counter"]
        for (method, route, status), n in sorted(self.requests.items()):
            lines.append(f'pitfleet_requests_total{{method="{method}",route="{route}",status="{status}"}} {n}')
        lines += ["# HELP pitfleet_request_seconds Request latency, by route.",
                  "# TYPE pitfleet_request_seconds histogram"]
        for route, buckets in sorted(self._buckets.items()):
            total = 0
            for bound, n in zip((*BUCKETS_S, float("inf")), buckets, strict=True):
                total += n
                le = "+Inf" if bound == float("inf") else f"{bound:g}"
                lines.append(f'pitfleet_request_seconds_bucket{{route="{route}",le="{le}"}} {total}')
            lines.append(f'pitfleet_request_seconds_sum{{route="{route}"}} {self._sum[route]:.6f}')
            lines.append(f'pitfleet_request_seconds_count{{route="{route}"}} {self._count[route]}')
        lines += ["# HELP pitfleet_decisions_total Assignments answered, by source.",
                  "# TYPE pitfleet_decisions_total counter"]
        for source, n in sorted(self.decisions.items()):
            lines.append(f'pitfleet_decisions_total{{source="{source}"}} {n}')
        lines += ["# HELP pitfleet_fallbacks_total Assignments the fallback rule answered, by reason.",
                  "# TYPE pitfleet_fallbacks_total counter"]
        for reason, n in sorted(self.fallbacks.items()):
            lines.append(f'pitfleet_fallbacks_total{{reason="{reason}"}} {n}')
        lines += ["# HELP pitfleet_shed_by_reason_total Requests refused for load, by reason.",
                  "# TYPE pitfleet_shed_by_reason_total counter"]
        for reason, n in sorted(self.shed_by.items()):
            lines.append(f'pitfleet_shed_by_reason_total{{reason="{reason}"}} {n}')
        lines += ["# HELP pitfleet_loop_lag_seconds How late the event loop ran at its last check.",
                  "# TYPE pitfleet_loop_lag_seconds gauge", f"pitfleet_loop_lag_seconds {self.loop_lag_s:.6f}",
                  "# HELP pitfleet_loop_lag_max_seconds The latest the event loop ran since the start.",
                  "# TYPE pitfleet_loop_lag_max_seconds gauge",
                  f"pitfleet_loop_lag_max_seconds {self.loop_lag_max_s:.6f}",
                  "# TYPE pitfleet_shed_total counter", f"pitfleet_shed_total {self.shed}",
                  "# TYPE pitfleet_events_total counter", f"pitfleet_events_total {self.events}",
                  "# TYPE pitfleet_event_duplicates_total counter",
                  f"pitfleet_event_duplicates_total {self.duplicates}"]
        return "\n".join(lines) + "\n"
