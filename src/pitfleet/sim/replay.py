"""Animated replay of one shift as a GIF or an MP4: trucks coloured by state, queues counted at their sites.

The shift's state is recorded at fixed sim-time intervals (the engine's trace: every truck's cell and state),
then drawn frame by frame over the static map of ``pitfleet simulate --render`` (:func:`mine_figure`). The map
is drawn once; each frame restores it and draws only what moves (the trucks, each site's queue count, the
clock line of the title), so a frame costs a few milliseconds whatever the map's size. Frames are quantised to
one fixed palette (the map's colours and the truck-state colours) and written to the GIF as they are drawn:
each frame stores only the pixels that changed since the one before (the rest transparent), so memory stays
flat over the shift and a frame of ten moving trucks takes under a kilobyte on average.

The file is kept under ``max_bytes`` (10 MB by default): a replay that would be larger is drawn again with
fewer frames (evenly spaced over the shift, so it still covers the whole shift), until it fits.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pitfleet._io import atomic_write_bytes
from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.mine.limits import (
    DEFAULT_REPLAY_FPS,
    DEFAULT_REPLAY_FRAMES,
    MAX_REPLAY_BYTES,
    MAX_REPLAY_FPS,
    MAX_REPLAY_FRAMES,
    MAX_REPLAY_SIDE_PX,
    MIN_REPLAY_BYTES,
    MIN_REPLAY_FRAMES,
    MIN_TRACE_INTERVAL_S,
)
from pitfleet.mine.model import Mine
from pitfleet.mine.render import DPI, figure_text, graph_layout, mine_figure
from pitfleet.mine.routing import Router
from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.engine import Engine
from pitfleet.sim.render import STATE_COLOURS
from pitfleet.sim.shift import simulate
from pitfleet.sim.state import STATE_NAMES, SimConfig, TruckState

REPLAY_SUFFIXES = (".gif", ".mp4")
"""the formats a replay is written in, by the file's suffix (MP4 needs ffmpeg on PATH)"""
MAX_FIT_ATTEMPTS = 8
"""encodings tried to fit the byte cap before giving up: each try has at most half the frames of the one before
(fewer when the last overflowed early), so 8 tries go from 2,000 frames down to 15 or fewer"""

MAX_SPRITES = 4096
"""text sprites (queue labels, words of the clock line) a painter keeps; the cache starts again when full"""

_TRANSPARENT = 255
"""palette index of the pixels a GIF frame leaves as the frame before had them"""
_QUEUE_STATES = (TruckState.QUEUE_LOAD, TruckState.QUEUE_DUMP, TruckState.QUEUE_FUEL)
_SERVED_STATES = (TruckState.SPOT, TruckState.LOAD, TruckState.DUMP, TruckState.REFUEL)
_TRAVEL_STATES = (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED)
_QUEUE_LABEL_COLOUR = "#7a0000"
_TEXT_COLOUR = "#000000"
_SITE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")


@dataclass(frozen=True)
class ReplayInfo:
    """What a replay file holds.

    Attributes:
        path: the file written.
        frames: frames in the file.
        samples: states recorded over the shift (the frames are evenly spaced among them).
        interval_s: simulated seconds between two frames (on average).
        fps: frames per second of playback.
        width_px: frame width, pixels.
        height_px: frame height, pixels.
        bytes: the file's size.
        attempts: encodings it took to fit the byte cap (1 when the first fitted).
    """

    path: Path
    frames: int
    samples: int
    interval_s: float
    fps: int
    width_px: int
    height_px: int
    bytes: int
    attempts: int


def replay_format(path: str | os.PathLike[str], flag: str = "path") -> str:
    """The format of a replay file from its suffix (``.gif`` or ``.mp4``), checked before any work is done.

    Args:
        path: the replay file.
        flag: the name of the setting or flag the path came from, for the error message.

    Returns:
        ``".gif"`` or ``".mp4"``.

    Raises:
        PitfleetError: another suffix, or ``.mp4`` while ffmpeg is not on PATH.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in REPLAY_SUFFIXES:
        raise PitfleetError(f"{flag}: {figure_text(path)} should end in .gif or .mp4; give a .gif (or an .mp4 where "
                            "ffmpeg is installed)")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise PitfleetError(f"{flag}: writing an .mp4 needs ffmpeg, which is not on PATH; install ffmpeg (e.g. apt "
                            "install ffmpeg) or write a .gif")
    return suffix


def replay_interval_s(hours: float, frames: int = DEFAULT_REPLAY_FRAMES) -> float:
    """The trace interval that records ``frames`` states over a shift of ``hours`` (at least 1 s)."""
    return max(MIN_TRACE_INTERVAL_S, hours * 3600.0 / max(frames, 1))


def _check_settings(fps: int, frames: int, max_bytes: int) -> None:
    if not 1 <= fps <= MAX_REPLAY_FPS:
        raise ConfigError(f"fps: must be 1..{MAX_REPLAY_FPS}, got {fps}; GIF delays are in hundredths of a second")
    if not MIN_REPLAY_FRAMES <= frames <= MAX_REPLAY_FRAMES:
        raise ConfigError(f"frames: must be {MIN_REPLAY_FRAMES}..{MAX_REPLAY_FRAMES}, got {frames}; a replay "
                          "spreads its frames evenly over the shift")
    if max_bytes < MIN_REPLAY_BYTES:
        raise ConfigError(f"max_bytes: must be at least {MIN_REPLAY_BYTES:,}, got {max_bytes:,}; one frame of "
                          "the map alone takes up to about 100 kB")


def render_replay(mine: Mine, dispatcher: Dispatcher, path: str | os.PathLike[str], config: SimConfig | None = None,
                  *, frames: int = DEFAULT_REPLAY_FRAMES, fps: int = DEFAULT_REPLAY_FPS,
                  max_bytes: int = MAX_REPLAY_BYTES, router: Router | None = None,
                  title: str | None = None) -> ReplayInfo:
    """Simulate one shift, recording its state at fixed sim-time intervals, and write it as an animation.

    Args:
        mine: a validated mine.
        dispatcher: the shift's dispatcher.
        path: the ``.gif`` or ``.mp4`` to write (atomically; MP4 needs ffmpeg on PATH).
        config: the shift's settings; its ``trace_interval_s`` is replaced by one that records ``frames``
            states over the shift.
        frames: frames of the replay, evenly spaced in simulated time, 2..2000.
        fps: frames per second of playback, 1..50.
        max_bytes: the file is kept under this size by drawing fewer frames when needed.
        router: a router of this mine to reuse.
        title: the first line of each frame's title (default: the mine's name and the dispatcher's).

    Returns:
        What the file holds.

    Raises:
        PitfleetError: a bad suffix, ``.mp4`` without ffmpeg, or a setting out of its range.
    """
    fmt = replay_format(path)
    _check_settings(fps, frames, max_bytes)
    config = config or SimConfig()
    config = replace(config, trace_interval_s=replay_interval_s(config.hours, frames))
    engines: list[Engine] = []
    simulate(mine, dispatcher, config, router=router, engine_out=engines)
    name = getattr(dispatcher, "name", type(dispatcher).__name__)
    return _write(engines[0], Path(path), fmt, fps=fps, frames=frames, max_bytes=max_bytes,
                  title=title or f"{mine.name}: {name}, seed {config.seed}", flag="path")


def write_replay(engine: Engine, path: str | os.PathLike[str], *, frames: int = DEFAULT_REPLAY_FRAMES,
                 fps: int = DEFAULT_REPLAY_FPS, max_bytes: int = MAX_REPLAY_BYTES,
                 title: str | None = None, flag: str = "path") -> ReplayInfo:
    """Write the replay of a finished shift whose trace was recorded (``SimConfig.trace_interval_s > 0``).

    Args:
        engine: the shift's engine (``simulate(..., engine_out=...)``).
        path: the ``.gif`` or ``.mp4`` to write (atomically).
        frames: the most frames, spread evenly over the recorded states, 2..2000.
        fps: frames per second of playback, 1..50.
        max_bytes: the file is kept under this size by drawing fewer frames when needed.
        title: the first line of each frame's title (default: the mine's name).
        flag: the name of the setting or flag the path came from, for error messages (the CLI's ``--replay``).

    Returns:
        What the file holds.

    Raises:
        PitfleetError: a bad suffix, ``.mp4`` without ffmpeg, a setting out of range, or no trace recorded.
    """
    fmt = replay_format(path, flag)
    _check_settings(fps, frames, max_bytes)
    return _write(engine, Path(path), fmt, fps=fps, frames=frames, max_bytes=max_bytes, title=title, flag=flag)


def _write(engine: Engine, path: Path, fmt: str, *, fps: int, frames: int, max_bytes: int,
           title: str | None, flag: str) -> ReplayInfo:
    if not engine.trace_rows:
        raise ConfigError("trace_interval_s: the shift recorded no trace; run it with trace_interval_s > 0 "
                          "(render_replay sets it)")
    times = np.asarray(engine.trace_times, dtype=float)
    rows = np.stack(engine.trace_rows)  # (samples, trucks, 3): row, col, state
    painter = ReplayPainter(engine.mine, title or engine.mine.name, engine.end_s,
                            [STATE_NAMES[s] for s in sorted(set(np.unique(rows[:, :, 2]).tolist()))])
    try:
        encode = _encode_gif if fmt == ".gif" else _encode_mp4
        count = min(frames, len(times))
        for attempt in range(1, MAX_FIT_ATTEMPTS + 1):
            picks = np.unique(np.linspace(0, len(times) - 1, count).round().astype(int))
            data = encode(painter, times[picks], rows[picks], fps, max_bytes, flag)
            if isinstance(data, bytes):
                atomic_write_bytes(path, data)
                interval = float(np.diff(times[picks]).mean()) if len(picks) > 1 else 0.0
                return ReplayInfo(path, len(picks), len(times), interval, fps, painter.width, painter.height,
                                  len(data), attempt)
            if count <= MIN_REPLAY_FRAMES:
                break
            # ``data`` frames fitted: try at most half the frames, fewer when it overflowed early (frames further
            # apart differ more, so each takes more bytes)
            count = max(MIN_REPLAY_FRAMES, min(len(picks) // 2, data * 3 // 4))
    finally:
        painter.close()
    raise PitfleetError(f"{flag}: the replay does not fit in {max_bytes:,} bytes (max_bytes) even with {count} "
                        "frames; raise max_bytes or draw a smaller map")


class ReplayPainter:
    """Draws frames of a shift over the static map, updating only the artists that move (blitting).

    Args:
        mine: the mine.
        title: the first line of the title (user text, drawn literally).
        end_s: the shift's length, seconds (for the clock).
        states: the truck states the legend lists.
    """

    def __init__(self, mine: Mine, title: str, end_s: float, states: Sequence[str]) -> None:
        from PIL import Image, ImageFont

        self.mine = mine
        self.end_s = end_s
        self._title = figure_text(title)
        self.fig = mine_figure(mine, title=title, truck_colours=STATE_COLOURS, legend_states=states)
        self.ax = self.fig.axes[0]
        ax = self.ax
        ax.set_title(f"{self._title}\n ")  # the second line is left blank for the clock, drawn per frame
        self.fig.tight_layout()
        width_in, height_in = self.fig.get_size_inches()
        self.dpi = DPI * min(1.0, MAX_REPLAY_SIDE_PX / (max(width_in, height_in) * DPI))
        self.fig.set_dpi(self.dpi)
        if mine.network is not None:
            layout = graph_layout(mine.network)
            span = float(max(np.ptp(layout[:, 0]), np.ptp(layout[:, 1]), 1e-9))
            self._xy: Callable[[np.ndarray], np.ndarray] = lambda cells: layout[cells[:, 0]]
            self._fan = 0.02 * span
        else:
            self._xy = lambda cells: cells[:, ::-1].astype(float)
            self._fan = 0.22
        self.trucks = ax.scatter(np.zeros(0), np.zeros(0), s=28, marker="o", edgecolors="black", linewidths=0.5,
                                 zorder=4, animated=True)
        self._colours = np.array([_rgba(STATE_COLOURS[name]) for name in STATE_NAMES])
        self.sites = list(mine.sites)
        site_cells = np.array([site.cell for site in self.sites], dtype=np.int64).reshape(-1, 2)
        self._site_xy = self._xy(site_cells) if len(site_cells) else np.zeros((0, 2))
        self._site_cells = site_cells
        canvas = self.fig.canvas
        canvas.draw()
        self._background = canvas.copy_from_bbox(self.fig.bbox)
        rgba = np.asarray(canvas.buffer_rgba())
        self.height, self.width = rgba.shape[:2]
        self._bg32 = rgba.view(np.uint32)[..., 0].copy()
        reserved = [_rgb(c) for c in (*STATE_COLOURS.values(), _QUEUE_LABEL_COLOUR, _TEXT_COLOUR, "#ffffff",
                                      *_SITE_COLOURS)]
        reserved = list(dict.fromkeys(reserved))
        quantised = Image.fromarray(np.ascontiguousarray(rgba[..., :3])).quantize(
            colors=_TRANSPARENT - len(reserved), method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        map_colours = np.array(quantised.getpalette() or [], dtype=np.int64).reshape(-1, 3)
        map_colours = map_colours[: _TRANSPARENT - len(reserved)]
        palette = np.vstack([np.array(reserved, dtype=np.int64), map_colours])
        self.palette = np.zeros((256, 3), dtype=np.uint8)
        self.palette[: len(palette)] = palette
        self.palette[_TRANSPARENT] = (255, 0, 255)
        self._lut = _nearest_lut(palette)
        for i, colour in enumerate(reserved):  # the exact state colours always map to themselves
            self._lut[colour[0] >> 3, colour[1] >> 3, colour[2] >> 3] = i
        self._bg_index = self._lut[rgba[..., 0] >> 3, rgba[..., 1] >> 3, rgba[..., 2] >> 3]
        self._rgba = rgba
        # The changing text (clock, queue counts) is drawn with Pillow from cached sprites: matplotlib lays out
        # and rasterises every glyph of a text artist at each draw, which was most of a frame's time.
        from matplotlib import font_manager

        regular = font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans"))
        bold = font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans", weight="bold"))
        self._status_font = ImageFont.truetype(regular, max(6, round(10 * self.dpi / 72)))
        self._label_font = ImageFont.truetype(bold, max(6, round(7 * self.dpi / 72)))
        renderer = canvas.get_renderer()
        box = ax.title.get_window_extent(renderer)
        self._status_at = (round((box.x0 + box.x1) / 2), round(self.height - (box.y0 + box.height / 4)))
        offset = np.array([6.0, -12.0]) * self.dpi / 72
        self._label_gap = round(offset[0])
        self._label_at = [(round(px + offset[0]), round(self.height - (py + offset[1])))
                          for px, py in (ax.transData.transform(self._site_xy) if len(self._site_xy) else [])]
        self._sprites: dict[tuple[str, bool, str], tuple[np.ndarray, int, int]] = {}
        self._widths: dict[str, float] = {}
        self._label_rgb = np.array(_rgb(_QUEUE_LABEL_COLOUR), dtype=np.float32)
        self._text_rgb = np.array(_rgb(_TEXT_COLOUR), dtype=np.float32)

    def close(self) -> None:
        """Close the figure."""
        import matplotlib.pyplot as plt

        plt.close(self.fig)

    def state_index(self, name: str) -> int:
        """The palette index of a truck state's colour."""
        colour = _rgb(STATE_COLOURS[name])
        return int(self._lut[colour[0] >> 3, colour[1] >> 3, colour[2] >> 3])

    def truck_xy(self, cells: np.ndarray) -> np.ndarray:
        """(trucks, 2) data coordinates of trucks at ``cells`` (trucks, 2): trucks sharing a cell fan out.

        The first truck of a cell sits on it, the others on a sunflower spiral around it, so a queue of n trucks
        shows n dots.
        """
        cells = np.asarray(cells, dtype=np.int64)
        n = len(cells)
        xy = self._xy(cells)
        if n == 0:
            return xy
        key = cells[:, 0] * 1_000_003 + cells[:, 1]
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
        starts = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
        first = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n) - first
        radius = self._fan * np.sqrt(rank)
        angle = rank * 2.4
        return xy + np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)

    def pixel(self, x: float, y: float) -> tuple[int, int]:
        """(row, column) of the frame pixel at data coordinates (x, y)."""
        px, py = self.ax.transData.transform((x, y))
        return int(self.height - py), int(px)

    def queues(self, cells: np.ndarray, states: np.ndarray) -> list[int]:
        """Trucks queued at each site (in ``mine.sites`` order) given every truck's cell and state."""
        queued = np.isin(states, _QUEUE_STATES)
        out = []
        for cell in self._site_cells:
            out.append(int(np.sum(queued & (cells[:, 0] == cell[0]) & (cells[:, 1] == cell[1]))))
        return out

    def _status(self, t: float, states: np.ndarray) -> str:
        minutes = int(t // 60)
        total = int(self.end_s // 60)
        travel = int(np.isin(states, _TRAVEL_STATES).sum())
        queued = int(np.isin(states, _QUEUE_STATES).sum())
        served = int(np.isin(states, _SERVED_STATES).sum())
        broken = int((states == TruckState.BROKEN).sum())
        return (f"{minutes // 60}:{minutes % 60:02d} of {total // 60}:{total % 60:02d} h: {travel} travelling, "
                f"{queued} queued, {served} at work, {broken} broken")

    def draw(self, t: float, cells: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Draw the shift at time ``t`` and return the frame as RGBA (height, width, 4) uint8.

        The frame is the canvas's own buffer (no copy): it is valid until the next draw.

        Args:
            t: simulated time, seconds.
            cells: (trucks, 2) every truck's cell.
            states: (trucks,) every truck's ``TruckState`` value.
        """
        self.fig.canvas.restore_region(self._background)
        cells = np.asarray(cells)
        states = np.asarray(states, dtype=np.int64)
        self.trucks.set_offsets(self.truck_xy(cells))
        self.trucks.set_facecolor(self._colours[states])
        self.ax.draw_artist(self.trucks)
        frame = self._rgba  # the text is blended straight into the canvas, which the next draw restores
        for (x, y), n in zip(self._label_at, self.queues(cells, states), strict=True):
            if n:
                self._label(frame, f"{n} queued", x, y)
        self._status_line(frame, self._status(t, states))
        return frame

    def _sprite(self, text: str, bold: bool, anchor: str) -> tuple[np.ndarray, int, int]:
        """(alpha (h, w, 1) in [0, 1], dx, dy) of ``text`` drawn with its ``anchor`` (Pillow's) at (0, 0), cached."""
        from PIL import Image, ImageDraw

        key = (text, bold, anchor)
        sprite = self._sprites.get(key)
        if sprite is None:
            font = self._label_font if bold else self._status_font
            x0, y0, x1, y1 = (round(v) for v in font.getbbox(text, anchor=anchor))
            image = Image.new("L", (max(1, x1 - x0), max(1, y1 - y0)))
            ImageDraw.Draw(image).text((-x0, -y0), text, fill=255, font=font, anchor=anchor)
            sprite = (np.asarray(image, dtype=np.float32)[..., None] / 255.0, x0, y0)
            if len(self._sprites) >= MAX_SPRITES:
                self._sprites.clear()
            self._sprites[key] = sprite
        return sprite

    def _blend(self, frame: np.ndarray, alpha: np.ndarray, top: int, left: int, colour: np.ndarray) -> None:
        """Blend ``colour`` into ``frame`` through ``alpha`` placed with its top-left corner at (top, left)."""
        r0, c0 = max(0, top), max(0, left)
        r1, c1 = min(self.height, top + alpha.shape[0]), min(self.width, left + alpha.shape[1])
        if r0 >= r1 or c0 >= c1:
            return
        a = alpha[r0 - top:r1 - top, c0 - left:c1 - left]
        region = frame[r0:r1, c0:c1, :3]
        region[...] = (region * (1.0 - a) + colour * a + 0.5).astype(np.uint8)

    def _label(self, frame: np.ndarray, text: str, x: int, y: int) -> None:
        """A queue label with its top-left at pixel (x, y), or left of its site where it would run off the edge."""
        alpha, dx, dy = self._sprite(text, True, "lt")
        left = x + dx
        if left + alpha.shape[1] > self.width:
            left = x - 2 * self._label_gap - alpha.shape[1]
        self._blend(frame, alpha, y + dy, left, self._label_rgb)

    def _status_line(self, frame: np.ndarray, text: str) -> None:
        """The clock line centred on its place, word by word: the words repeat from frame to frame (cached)."""
        font = self._status_font
        words = text.split(" ")
        space = font.getlength(" ")
        widths = [self._word_width(word) for word in words]
        x = self._status_at[0] - (sum(widths) + space * (len(words) - 1)) / 2
        ascent, descent = font.getmetrics()
        baseline = round(self._status_at[1] + (ascent - descent) / 2)
        for word, width in zip(words, widths, strict=True):
            alpha, dx, dy = self._sprite(word, False, "ls")
            self._blend(frame, alpha, baseline + dy, round(x) + dx, self._text_rgb)
            x += width + space

    def _word_width(self, word: str) -> float:
        width = self._widths.get(word)
        if width is None:
            width = self._widths[word] = float(self._status_font.getlength(word))
        return width

    def index_frame(self, rgba: np.ndarray) -> np.ndarray:
        """The frame as palette indices (height, width) uint8: the map's pixels keep their index."""
        changed = np.flatnonzero(rgba.view(np.uint32).reshape(-1) != self._bg32.reshape(-1))
        out = self._bg_index.copy()
        # integer indices: a boolean mask costs the whole frame twice
        out.reshape(-1)[changed] = self.colour_index(rgba.reshape(-1, 4)[changed])
        return out

    def colour_index(self, pixels: np.ndarray) -> np.ndarray:
        """The palette index (n,) uint8 of each of ``pixels`` (n, 3 or 4) uint8."""
        return self._lut[pixels[:, 0] >> 3, pixels[:, 1] >> 3, pixels[:, 2] >> 3]


def _rgb(colour: str) -> tuple[int, int, int]:
    from matplotlib.colors import to_rgb

    r, g, b = to_rgb(colour)
    return round(r * 255), round(g * 255), round(b * 255)


def _rgba(colour: str) -> tuple[float, float, float, float]:
    from matplotlib.colors import to_rgba

    return to_rgba(colour)


def _nearest_lut(palette: np.ndarray) -> np.ndarray:
    """(32, 32, 32) uint8: the nearest palette entry to the centre of each 5-bit-per-channel colour bin."""
    centres = np.arange(32, dtype=np.float32) * 8 + 4
    grid = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), axis=-1).reshape(-1, 3)
    colours = palette.astype(np.float32)
    norms = (colours**2).sum(axis=1)
    out = np.empty(len(grid), dtype=np.uint8)
    for start in range(0, len(grid), 8192):  # |c - p|^2 = |c|^2 - 2 c.p + |p|^2; |c|^2 does not change the argmin
        chunk = grid[start:start + 8192]
        out[start:start + 8192] = (norms[None, :] - 2.0 * chunk @ colours.T).argmin(axis=1)
    return out.reshape(32, 32, 32)


def _frames(painter: ReplayPainter, times: np.ndarray, rows: np.ndarray) -> Iterator[np.ndarray]:
    for t, row in zip(times, rows, strict=True):
        yield painter.draw(float(t), row[:, :2], row[:, 2])


def _encode_gif(painter: ReplayPainter, times: np.ndarray, rows: np.ndarray, fps: int, max_bytes: int,
                flag: str = "path") -> bytes | int:
    """The GIF of these frames, or, as soon as it grows past ``max_bytes``, how many frames fitted."""
    from PIL import GifImagePlugin, Image

    out = io.BytesIO()
    width, height = painter.width, painter.height
    out.write(b"GIF89a" + width.to_bytes(2, "little") + height.to_bytes(2, "little")
              + bytes((0xF7, 0, 0)) + painter.palette.tobytes())
    out.write(b"!\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00")  # loop for ever
    delay_ms = 10 * max(2, round(100 / fps))
    previous: np.ndarray | None = None
    for written, rgba in enumerate(_frames(painter, times, rows)):
        frame = painter.index_frame(rgba)
        if previous is None:
            chunks = GifImagePlugin.getdata(Image.fromarray(frame), (0, 0), duration=delay_ms, disposal=1)
        else:
            changed = frame != previous
            rows_hit = np.flatnonzero(changed.any(axis=1))
            if len(rows_hit) == 0:  # nothing moved: a 1-pixel transparent frame keeps the timing
                patch = np.full((1, 1), _TRANSPARENT, dtype=np.uint8)
                top = left = 0
            else:
                cols_hit = np.flatnonzero(changed.any(axis=0))
                top, bottom, left, right = rows_hit[0], rows_hit[-1] + 1, cols_hit[0], cols_hit[-1] + 1
                patch = frame[top:bottom, left:right].copy()
                patch[~changed[top:bottom, left:right]] = _TRANSPARENT
            chunks = GifImagePlugin.getdata(Image.fromarray(patch), (int(left), int(top)), duration=delay_ms,
                                            disposal=1, transparency=_TRANSPARENT)
        for chunk in chunks:
            out.write(chunk)
        if out.tell() + 1 > max_bytes:  # the trailer takes one byte
            return written  # the frames before this one fitted
        previous = frame
    out.write(b";")
    return out.getvalue()


def _encode_mp4(painter: ReplayPainter, times: np.ndarray, rows: np.ndarray, fps: int, max_bytes: int,
                flag: str = "path") -> bytes | int:
    """The H.264 MP4 of these frames (through ffmpeg), or, when it is larger than ``max_bytes``, how many frames
    would have fitted at the same bytes per frame."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise PitfleetError(f"{flag}: writing an .mp4 needs ffmpeg, which is not on PATH; install ffmpeg (e.g. apt "
                            "install ffmpeg) or write a .gif")
    with tempfile.TemporaryDirectory(prefix="pitfleet-replay-") as folder:
        target = Path(folder) / "replay.mp4"
        command = [ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
                   "-s", f"{painter.width}x{painter.height}", "-r", str(fps), "-i", "-",
                   "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-pix_fmt", "yuv420p",
                   "-crf", "28", "-preset", "veryfast", "-movflags", "+faststart", str(target)]
        with tempfile.TemporaryFile() as errors:
            process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=errors)
            assert process.stdin is not None
            try:
                for rgba in _frames(painter, times, rows):
                    process.stdin.write(np.ascontiguousarray(rgba[..., :3]).tobytes())
                process.stdin.close()
            except BrokenPipeError:
                pass
            code = process.wait()
            errors.seek(0)
            detail = errors.read().decode(errors="replace").strip().splitlines()
        if code != 0 or not target.is_file():
            last = detail[-1] if detail else f"exit status {code}"
            raise PitfleetError(f"{flag}: ffmpeg could not write the .mp4 ({figure_text(last)}); check that its build "
                                "has libx264, or write a .gif")
        size = target.stat().st_size
        if size > max_bytes:
            return len(times) * max_bytes // size
        return target.read_bytes()


__all__ = [
    "DEFAULT_REPLAY_FPS", "DEFAULT_REPLAY_FRAMES", "MAX_REPLAY_BYTES", "MAX_REPLAY_FPS", "MAX_REPLAY_FRAMES",
    "MAX_REPLAY_SIDE_PX", "MIN_REPLAY_FRAMES", "REPLAY_SUFFIXES", "ReplayInfo", "ReplayPainter", "render_replay",
    "replay_format", "replay_interval_s", "write_replay",
]
