"""The animated replay of a shift: frame count, size cap, colours by state, queues, MP4 through ffmpeg, errors."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pitfleet.cli import main
from pitfleet.dispatch import make_dispatcher
from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.mine import load_mine, preset
from pitfleet.mine.limits import MAX_REPLAY_BYTES, MAX_REPLAY_SIDE_PX
from pitfleet.sim import STATE_NAMES, SimConfig, TruckState, simulate
from pitfleet.sim import replay as replay_module
from pitfleet.sim.render import STATE_COLOURS
from pitfleet.sim.replay import ReplayPainter, render_replay, replay_format, write_replay

GRAPH_MINE = Path(__file__).resolve().parents[1] / "data" / "graph_mine.toml"
QUEUES = (TruckState.QUEUE_LOAD, TruckState.QUEUE_DUMP, TruckState.QUEUE_FUEL)


@pytest.fixture(scope="module")
def engine():
    """A 1-hour shift of the simple preset (6 trucks) traced every 5 minutes: 12 samples, queues from the second."""
    engines: list = []
    simulate(preset("simple"), make_dispatcher("greedy"), SimConfig(hours=1, seed=2, trace_interval_s=300),
             engine_out=engines)
    return engines[0]


@pytest.fixture(scope="module")
def painter(engine):
    rows = np.stack(engine.trace_rows)
    states = [STATE_NAMES[s] for s in sorted(set(rows[:, :, 2].ravel().tolist()))]
    out = ReplayPainter(engine.mine, f"{engine.mine.name}: greedy, seed 2", engine.end_s, states)
    yield out
    out.close()


@pytest.fixture(scope="module")
def gif(engine, tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "shift.gif"
    info = write_replay(engine, path, frames=12, fps=10, title=f"{engine.mine.name}: greedy, seed 2")
    return path, info


def decoded(path: Path) -> list[np.ndarray]:
    with Image.open(path) as image:
        frames = []
        for k in range(image.n_frames):
            image.seek(k)
            frames.append(np.asarray(image.convert("RGB")))
        return frames


def test_gif_has_one_frame_per_sample_at_the_fps_under_the_cap(gif):
    path, info = gif
    assert (info.frames, info.samples, info.interval_s, info.attempts) == (12, 12, 300.0, 1)
    assert path.read_bytes()[:6] == b"GIF89a"
    assert info.bytes == path.stat().st_size < MAX_REPLAY_BYTES
    with Image.open(path) as image:
        assert image.n_frames == 12
        assert image.size == (info.width_px, info.height_px)
        assert max(image.size) <= MAX_REPLAY_SIDE_PX
        durations = []
        for k in range(image.n_frames):
            image.seek(k)
            durations.append(image.info["duration"])
    assert durations == [100] * 12
    # the delta frames store few pixels: a whole 12-frame shift is a few times one full frame
    assert info.bytes < 4 * 100_000


def test_decoded_frames_are_the_drawn_frames(engine, painter, gif):
    """Delta frames with transparency composite back to exactly the quantised frames that were drawn."""
    path, _ = gif
    rows = np.stack(engine.trace_rows)
    frames = decoded(path)
    assert len(frames) == len(rows)
    for k in (0, 1, 6, 11):
        drawn = painter.palette[painter.index_frame(painter.draw(engine.trace_times[k], rows[k, :, :2],
                                                                 rows[k, :, 2]))]
        assert np.array_equal(frames[k], drawn), k
    assert not np.array_equal(frames[0], frames[6])  # the trucks moved
    # the clock line above the map changes from frame to frame and is drawn in the text colour
    top = painter.pixel(painter.ax.get_xlim()[0], painter.ax.get_ylim()[1])[0]  # the top edge of the map
    band = slice(0, top - 2)
    assert not np.array_equal(frames[0][band], frames[1][band])
    assert (frames[1][band] == 0).all(axis=-1).sum() > 50  # black text pixels


def test_trucks_are_coloured_by_state(engine, painter, gif):
    path, _ = gif
    rows = np.stack(engine.trace_rows)
    frames = decoded(path)
    checked: set[str] = set()
    for k in range(len(rows)):
        cells, states = rows[k, :, :2], rows[k, :, 2]
        xy = painter.truck_xy(cells)
        alone = [i for i in range(len(cells)) if (np.all(cells == cells[i], axis=1)).sum() == 1]
        for i in alone:
            name = STATE_NAMES[states[i]]
            r, c = painter.pixel(*xy[i])
            colour = tuple(int(STATE_COLOURS[name][j:j + 2], 16) for j in (1, 3, 5))  # "#rrggbb"
            assert tuple(frames[k][r, c]) == colour, (k, i, name)
            checked.add(name)
    assert len(checked) >= 3, checked


def test_queues_are_counted_at_their_sites_and_fanned_out(engine, painter):
    rows = np.stack(engine.trace_rows)
    label = painter.palette.tolist().index([0x7A, 0x00, 0x00])
    with_queue = without = 0
    for k in range(len(rows)):
        cells, states = rows[k, :, :2], rows[k, :, 2]
        counts = painter.queues(cells, states)
        queued = np.isin(states, QUEUES)
        for site, n in zip(painter.sites, counts, strict=True):
            at = np.all(cells == np.array(site.cell), axis=1)
            assert n == int((queued & at).sum())
        assert sum(counts) == int(queued.sum())  # every queued truck waits at a site
        xy = painter.truck_xy(cells)
        assert len(np.unique(xy.round(6), axis=0)) == len(xy)  # trucks sharing a cell fan out, one dot each
        frame = painter.index_frame(painter.draw(engine.trace_times[k], cells, states))
        shown = int((frame == label).sum())  # the queue labels are the only text in their colour
        if sum(counts):
            assert shown > 0, k
            with_queue += 1
        else:
            assert shown == 0, k
            without += 1
    assert with_queue and without


def test_fan_out_puts_the_first_truck_on_its_cell(painter):
    cells = np.array([[3, 4], [3, 4], [5, 6], [3, 4]])
    xy = painter.truck_xy(cells)
    assert np.allclose(xy[0], (4, 3)) and np.allclose(xy[2], (6, 5))
    assert not np.allclose(xy[1], (4, 3)) and not np.allclose(xy[3], xy[1])


def test_over_the_cap_fewer_frames_still_span_the_shift(engine, gif, tmp_path, monkeypatch):
    _, full = gif
    monkeypatch.setattr(replay_module, "MIN_REPLAY_BYTES", 1)
    three = write_replay(engine, tmp_path / "three.gif", frames=3, fps=10)
    cap = (three.bytes + full.bytes) // 2  # 12 frames do not fit, 3 do
    info = write_replay(engine, tmp_path / "small.gif", frames=12, fps=10, max_bytes=cap)
    assert info.bytes == (tmp_path / "small.gif").stat().st_size <= cap
    assert 2 <= info.frames < 12 and info.attempts >= 2
    assert info.interval_s * (info.frames - 1) == pytest.approx(engine.trace_times[-1])  # first to last sample
    assert len(decoded(tmp_path / "small.gif")) == info.frames
    # a cap no frame fits: refused, nothing written
    with pytest.raises(PitfleetError, match=r"path: the replay does not fit in 1,000 bytes \(max_bytes\)"):
        write_replay(engine, tmp_path / "none.gif", frames=12, max_bytes=1000)
    assert not (tmp_path / "none.gif").exists()


def test_render_replay_records_the_shift_itself(tmp_path, caplog):
    mine = load_mine(GRAPH_MINE)  # a road-graph mine: trucks drawn at the graph's node positions
    info = render_replay(mine, make_dispatcher("greedy"), tmp_path / "g.gif", SimConfig(hours=0.5), frames=6,
                         fps=5)
    assert (info.frames, info.samples, info.interval_s) == (6, 6, 300.0)
    assert not caplog.records, [r.getMessage() for r in caplog.records]  # no aspect warning from matplotlib
    with Image.open(tmp_path / "g.gif") as image:
        assert image.n_frames == 6 and image.info["duration"] == 200


def test_bad_settings_are_refused_with_one_line(engine, tmp_path, monkeypatch):
    gif = tmp_path / "a.gif"
    for kwargs, phrase in (({"fps": 0}, "fps: must be 1..50, got 0"), ({"fps": 51}, "fps: must be 1..50"),
                           ({"frames": 1}, "frames: must be 2..2000, got 1"), ({"frames": 2001}, "frames: must be"),
                           ({"max_bytes": 10}, "max_bytes: must be at least 200,000")):
        with pytest.raises(ConfigError, match=phrase):
            write_replay(engine, gif, **kwargs)
    with pytest.raises(PitfleetError, match=r"path: .*a\.png should end in \.gif or \.mp4"):
        write_replay(engine, tmp_path / "a.png")
    monkeypatch.setattr(replay_module.shutil, "which", lambda name: None)
    with pytest.raises(PitfleetError, match="needs ffmpeg, which is not on PATH; install ffmpeg"):
        replay_format(tmp_path / "a.MP4", "--replay")
    untraced: list = []
    simulate(preset("simple"), make_dispatcher("greedy"), SimConfig(hours=0.2), engine_out=untraced)
    with pytest.raises(ConfigError, match="trace_interval_s: the shift recorded no trace"):
        write_replay(untraced[0], gif)
    assert not gif.exists()


def fake_ffmpeg(folder: Path, body: str) -> None:
    """An ``ffmpeg`` on PATH that runs ``body`` (Python, with ``args``: its arguments)."""
    folder.mkdir()
    script = folder / "ffmpeg"
    script.write_text(f"#!{sys.executable}\nimport sys\nargs = sys.argv[1:]\n{body}\n", encoding="utf-8")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)


def test_mp4_pipes_rgb_frames_to_ffmpeg(engine, tmp_path, monkeypatch):
    fake_ffmpeg(tmp_path / "bin", "data = sys.stdin.buffer.read()\n"
                "open(args[-1], 'w').write(args[args.index('-s') + 1] + ' ' + str(len(data)))")
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    info = write_replay(engine, tmp_path / "a.mp4", frames=5, fps=8)
    size, got = (tmp_path / "a.mp4").read_text().split()
    assert size == f"{info.width_px}x{info.height_px}" and info.frames == 5
    assert int(got) == 5 * info.width_px * info.height_px * 3


def test_mp4_ffmpeg_failure_is_one_line(engine, tmp_path, monkeypatch):
    fake_ffmpeg(tmp_path / "bin", "sys.stdin.buffer.read()\nprint(\"Unknown encoder 'libx264'\", file=sys.stderr)\n"
                "sys.exit(1)")
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    with pytest.raises(PitfleetError, match=r"ffmpeg could not write the \.mp4 \(Unknown encoder 'libx264'\)"):
        write_replay(engine, tmp_path / "a.mp4", frames=3)
    assert not (tmp_path / "a.mp4").exists()


def run_main(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_replay_flag(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(["simulate", "--mine", "simple", "--hours", "0.5", "--replay", "r.gif",
                               "--replay-frames", "6", "--replay-fps", "5"], capsys)
    assert code == 0, err
    assert "wrote r.gif" in out
    with Image.open("r.gif") as image:
        assert image.n_frames == 6 and image.info["duration"] == 200
    # with --trace, the replay draws the trace's samples (here 3 of them) and the trace keeps its interval
    code, out, err = run_main(["simulate", "--mine", "simple", "--hours", "0.5", "--replay", "t.gif", "--trace",
                               "t.npz", "--trace-interval", "600"], capsys)
    assert code == 0, err
    assert np.load("t.npz")["time_s"].tolist() == [0.0, 600.0, 1200.0]
    with Image.open("t.gif") as image:
        assert image.n_frames == 3


@pytest.mark.parametrize(("argv", "phrases"), [
    (["--replay", "r.png"], ["--replay: r.png should end in .gif or .mp4"]),
    (["--replay", "r.mp4"], ["--replay: writing an .mp4 needs ffmpeg", "write a .gif"]),
    (["--replay", "missing/r.gif"], ["--replay: folder missing does not exist"]),
    (["--replay-frames", "10"], ["--replay-frames: applies to --replay", "give --replay"]),
    (["--replay-fps", "10"], ["--replay-fps: applies to --replay"]),
    (["--replay", "r.gif", "--replay-frames", "2001"], ["--replay-frames must be at most 2000, got 2001"]),
    (["--replay", "r.gif", "--replay-frames", "1"], ["--replay-frames must be at least 2, got 1"]),
    (["--replay", "r.gif", "--replay-fps", "51"], ["--replay-fps must be at most 50, got 51"]),
    (["--replay", "r.gif", "--replay-fps", "x"], ["--replay-fps must be a whole number, got 'x'"]),
])
def test_simulate_replay_errors_are_one_line(argv, phrases, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(replay_module.shutil, "which", lambda name: None)
    code, out, err = run_main(["simulate", "--mine", "simple", "--hours", "0.2", *argv], capsys)
    assert code == 2 and out == ""
    assert "Traceback" not in err
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1 and lines[0].startswith("pitfleet"), err
    for phrase in phrases:
        assert phrase in lines[0], err
    assert not list(tmp_path.glob("r.*"))


def test_simulate_replay_ffmpeg_failure_names_the_flag(tmp_path, capsys, monkeypatch):
    """A failure after the shift is one line naming --replay; the outputs written before it are kept."""
    monkeypatch.chdir(tmp_path)
    fake_ffmpeg(tmp_path / "bin", "sys.stdin.buffer.read()\nprint('Unknown encoder', file=sys.stderr)\nsys.exit(1)")
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    code, out, err = run_main(["simulate", "--mine", "simple", "--hours", "0.2", "--json", "k.json", "--replay",
                               "r.mp4", "--replay-frames", "3"], capsys)
    assert code == 2 and out == "" and "Traceback" not in err
    assert err.strip() == ("pitfleet: error: --replay: ffmpeg could not write the .mp4 (Unknown encoder); check "
                           "that its build has libx264, or write a .gif")
    assert Path("k.json").is_file() and not Path("r.mp4").exists()
