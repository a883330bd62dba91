"""The Ray backend of pitfleet reproduce: the same rows as the local backend, and a cell whose worker dies is
retried, then recorded, never lost. One local Ray instance (127.0.0.1, no dashboard, no usage statistics) serves
the whole test session; it takes about 5 s and 0.75 GB to start, so this is the only module that starts Ray."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pitfleet.experiments.backends import RAY_ENV, RAY_WORKER_DIED, RayBackend, start_ray

# Ray reads RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER once, when it is first imported: set before that import (as
# start_ray does before its own), or its node takes the machine's interface address instead of 127.0.0.1
for _name, _value in RAY_ENV.items():
    os.environ.setdefault(_name, _value)
ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'pitfleet[ray]')")

from pitfleet.experiments.reproduce import plan, reproduce  # noqa: E402

pytestmark = pytest.mark.slow
TIMING = ("wall_s", "train_wall_s")


@pytest.fixture(scope="session")
def ray_instance() -> Iterator[None]:
    """One local Ray instance of 2 CPUs for the whole test session, kept on 127.0.0.1."""
    from pitfleet.errors import PitfleetError

    for attempt in range(2):  # Ray's own start-up timeouts (30 s) can pass on a heavily loaded machine
        try:
            started = start_ray(num_cpus=2)
            break
        except PitfleetError as err:
            if attempt == 1:
                pytest.skip(f"Ray did not start here twice: {err}")
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
    yield
    if started:
        ray.shutdown()


def _rows(path: Path) -> list[dict[str, Any]]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING}
            for line in path.read_text().splitlines() if line.strip()]


def test_ray_rows_equal_local_rows(ray_instance: None, tmp_path: Path) -> None:
    p = plan("tiny", ["fleet", "robustness"])
    reproduce(p, tmp_path / "local", workers=1, progress=False, report=False, log=lambda _line: None)
    outcome = reproduce(p, tmp_path / "ray", workers=2, backend="ray", progress=False, report=False,
                        log=lambda _line: None)
    assert outcome.failed == []
    for suite in p.suites:
        local, remote = _rows(tmp_path / "local" / f"{suite}.jsonl"), _rows(tmp_path / "ray" / f"{suite}.jsonl")
        assert len(local) == len(p.cells[suite])
        assert remote == local


def test_the_local_instance_stays_on_127_0_0_1(ray_instance: None) -> None:
    assert [n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]] == ["127.0.0.1"]


def _dies(cell: dict[str, Any], out: str) -> dict[str, Any]:
    if cell["name"] == "die":
        os._exit(3)
    return {"status": "ok", "error": None, "wall_s": 0.0, "value": cell["name"]}


def test_a_cell_whose_ray_worker_dies_is_retried_then_recorded(ray_instance: None) -> None:
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this file
    cells = [{"suite": "s", "name": n, "params": {}} for n in ("a", "die", "b")]
    results: dict[str, dict[str, Any]] = {}
    RayBackend(2, fn=_dies).run(cells, "", lambda _c: None, lambda c, r: results.__setitem__(c["name"], r))
    assert sorted(results) == ["a", "b", "die"]
    assert results["die"]["status"] == "failed" and results["die"]["error"].startswith(RAY_WORKER_DIED)
    assert results["a"]["value"] == "a" and results["b"]["status"] == "ok"


def test_a_local_instance_off_loopback_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """If ray was imported before the variables were set, its node takes the interface address: start_ray
    shuts it down and says why instead of serving on the network (faked here: no second instance is started)."""
    from pitfleet.errors import PitfleetError

    calls: list[str] = []
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kw: calls.append("init"))
    monkeypatch.setattr(ray, "nodes", lambda: [{"NodeManagerAddress": "192.0.2.2", "Alive": True}])
    monkeypatch.setattr(ray, "shutdown", lambda: calls.append("shutdown"))
    with pytest.raises(PitfleetError, match=r"bound to 192\.0\.2\.2, not 127\.0\.0\.1"):
        start_ray(num_cpus=1)
    assert calls == ["init", "shutdown"]
