"""Mine and config files that are not regular files are refused at once, and no read exceeds its limit."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pitfleet.errors import ConfigError, MineError, PitfleetError
from pitfleet.learn.config import load_config
from pitfleet.mine import load_mine, resolve_mine
from pitfleet.mine.files import FileRefusedError, read_bounded_text

needs_fifo = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
needs_dev_zero = pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero here")


def _within(seconds: float, func: Callable[[], Any]) -> BaseException:
    """Run ``func`` in a thread; return what it raised, failing the test if it did not finish in time."""
    caught: list[BaseException] = []

    def target() -> None:
        try:
            func()
        except BaseException as err:
            caught.append(err)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), "reading hung"
    assert caught, "it was not refused"
    return caught[0]


@needs_fifo
@pytest.mark.parametrize("loader", [load_mine, resolve_mine, load_config])
def test_fifo_is_refused_without_hanging(tmp_path: Path, loader: Callable[[Any], Any]) -> None:
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    err = _within(5, lambda: loader(str(fifo)))
    assert isinstance(err, (MineError, ConfigError)), err
    assert "FIFO" in str(err) and "fifo.toml" in str(err)
    assert "\n" not in str(err)


@needs_dev_zero
@pytest.mark.parametrize("loader", [load_mine, resolve_mine, load_config])
def test_device_is_refused(loader: Callable[[Any], Any]) -> None:
    err = _within(5, lambda: loader("/dev/zero"))
    assert isinstance(err, PitfleetError), err
    assert "device" in str(err) and "/dev/zero" in str(err)


def test_folder_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MineError, match="folder"):
        load_mine(tmp_path)
    with pytest.raises(ConfigError, match="folder"):
        load_config(tmp_path)


def test_read_stops_after_the_limit(tmp_path: Path) -> None:
    path = tmp_path / "big.toml"
    path.write_text("x" * 101)
    assert read_bounded_text(path, 101) == "x" * 101
    with pytest.raises(FileRefusedError, match="more than the limit of 100") as info:
        read_bounded_text(path, 100)
    assert info.value.too_large


def test_newlines_are_read_as_read_text_reads_them(tmp_path: Path) -> None:
    path = tmp_path / "crlf.toml"
    path.write_bytes(b"a\r\nb\rc\n")
    assert read_bounded_text(path, 100) == path.read_text(encoding="utf-8")
