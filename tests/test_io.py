"""The atomic writers and the one-writer lock."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pitfleet._io import (
    ExclusiveLock,
    OutputLockedError,
    atomic_write_bytes,
    atomic_write_text,
    remove_stale_temporaries,
)


def test_atomic_write_replaces_whole_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "a.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_write_private_mode(tmp_path: Path) -> None:
    target = tmp_path / "secret.bin"
    atomic_write_bytes(target, b"x", private=True)
    assert target.stat().st_mode & 0o777 == 0o600
    atomic_write_bytes(target, b"y")
    assert target.stat().st_mode & 0o077 != 0  # group/other bits follow the umask again


def test_atomic_write_into_missing_folder_fails_and_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write_text(tmp_path / "no" / "x.txt", "x")
    assert list(tmp_path.iterdir()) == []


def test_remove_stale_temporaries_only_touches_the_targets_own(tmp_path: Path) -> None:
    target = tmp_path / "last.pt"
    (tmp_path / ".last.pt.abc123.tmp").write_text("partial")
    (tmp_path / ".best.pt.abc123.tmp").write_text("other target")
    (tmp_path / "last.pt.keep").write_text("user file")
    removed = remove_stale_temporaries(target)
    assert [p.name for p in removed] == [".last.pt.abc123.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".best.pt.abc123.tmp", "last.pt.keep"]


def test_second_lock_is_refused_with_the_holders_pid(tmp_path: Path) -> None:
    lock_file = tmp_path / ".lock"
    with (ExclusiveLock(lock_file, "run folder r"),
          pytest.raises(OutputLockedError, match=rf"run folder r is in use by pid {os.getpid()}")):
        ExclusiveLock(lock_file, "run folder r").acquire()
    with ExclusiveLock(lock_file, "run folder r") as again:  # released on exit
        assert again.held


def test_lock_of_a_killed_process_is_free(tmp_path: Path) -> None:
    lock_file = tmp_path / ".lock"
    code = ("import sys, time; from pitfleet._io import ExclusiveLock; "
            f"ExclusiveLock({str(lock_file)!r}, 'x').acquire(); print('held', flush=True); time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        with pytest.raises(OutputLockedError, match=f"pid {child.pid}"):
            ExclusiveLock(lock_file, "x").acquire()
    finally:
        child.kill()
        child.wait(timeout=10)
    with ExclusiveLock(lock_file, "x"):
        pass


def test_lru_cache_evicts_the_least_recently_used() -> None:
    from pitfleet._lru import LRUCache

    cache: LRUCache[int] = LRUCache(2)
    cache.put("a", 1)
    cache.put("b", 2)
    assert cache.get("a") == 1  # "b" is now the least recently used
    cache.put("c", 3)
    assert "b" not in cache and cache.get("a") == 1 and cache.get("c") == 3 and len(cache) == 2
    with pytest.raises(ValueError, match="at least 1"):
        LRUCache(0)


def test_lru_cache_item_access_counts_as_use() -> None:
    from pitfleet._lru import LRUCache

    cache: LRUCache[int] = LRUCache(2)
    cache["a"] = 1
    cache["b"] = 2
    assert cache["a"] == 1  # "b" is now the least recently used
    cache["c"] = 3
    assert "b" not in cache and len(cache) == 2
    with pytest.raises(KeyError):
        cache["b"]


def test_router_route_cache_is_bounded() -> None:
    from pitfleet.mine import routing
    from pitfleet.mine.presets import preset

    mine = preset("simple", 1)
    router = routing.Router(mine)
    router._routes = routing.LRUCache(3)
    truck = mine.fleet_types()[0]
    sites = [site.symbol for site in mine.sites]
    for closed_row in range(6):  # six different closure states, one route list each
        router.routes(sites[0], sites[1], truck, False, 2, closed_cells=[(closed_row, 0)])
    assert len(router._routes) == 3


# --- PNGs and the trace: rendered in memory, then one atomic write -------------------------------------------
def _failing_savefig(self, fname, **kwargs) -> None:
    """A savefig that writes half a file where it was told to, then fails (a full disk, a bad artist)."""
    if hasattr(fname, "write"):
        fname.write(b"\x89PNG half")
    else:
        Path(fname).write_bytes(b"\x89PNG half")
    raise OSError("no space left on device")


def _png_writers(tmp_path: Path):
    """Every PNG writer of pitfleet, each as a function of its target path."""
    from pitfleet.learn.plot import plot_runs
    from pitfleet.mine.presets import preset
    from pitfleet.mine.render import render_png
    from pitfleet.sim import SimConfig
    from pitfleet.sim.engine import Engine
    from pitfleet.sim.render import render_shift_png

    mine = preset("simple", 1)
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("step,return,loss,eval_tons\n10,1.0,0.5,100\n20,2.0,0.25,\n")
    engine = Engine(mine, SimConfig(hours=0.1))
    return {
        "mine": lambda path: render_png(mine, path),
        "shift": lambda path: render_shift_png(engine, path),
        "plot": lambda path: plot_runs([run], path),
    }


def test_save_png_writes_a_png_and_closes_the_figure(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pitfleet._io import save_png

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    target = tmp_path / "a.png"
    assert save_png(fig, target, dpi=50) == target
    assert target.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    assert not plt.fignum_exists(fig.number)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


@pytest.mark.parametrize("writer", ["mine", "shift", "plot"])
def test_a_failing_png_save_leaves_no_temporary_and_the_old_file_whole(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, writer: str) -> None:
    from matplotlib.figure import Figure

    write = _png_writers(tmp_path)[writer]
    out = tmp_path / "out"
    out.mkdir()
    target = out / "view.png"
    write(target)
    old = target.read_bytes()
    assert old.startswith(b"\x89PNG\r\n\x1a\n")
    monkeypatch.setattr(Figure, "savefig", _failing_savefig)
    with pytest.raises(OSError, match="no space"):
        write(target)
    assert target.read_bytes() == old
    assert sorted(p.name for p in out.iterdir()) == ["view.png"]


def test_a_failing_trace_save_leaves_no_temporary_and_the_old_file_whole(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine.presets import preset
    from pitfleet.sim import SimConfig, simulate
    from pitfleet.sim.render import save_trace

    engines: list = []
    simulate(preset("simple", 1), make_dispatcher("greedy"), SimConfig(hours=0.1, trace_interval_s=60.0),
             engine_out=engines)
    engine = engines[0]
    target = tmp_path / "trace.npz"
    save_trace(engine, target)
    old = target.read_bytes()
    with np.load(target) as trace:
        assert trace["cells"].shape == (len(engine.trace_times), len(engine.trucks), 2)

    def half_savez(file, **arrays) -> None:
        (file.write if hasattr(file, "write") else Path(file).write_bytes)(b"PK half")
        raise OSError("no space left on device")

    monkeypatch.setattr(np, "savez_compressed", half_savez)
    with pytest.raises(OSError, match="no space"):
        save_trace(engine, target)
    assert target.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trace.npz"]
