"""Views of a mine: ASCII art for terminals and a PNG with terrain colours, obstacles, contours and sites.

A road-graph mine is drawn as its graph: the PNG lays nodes out from their positions (or on a circle when a node
has none) and the text view lists each road with its length.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pitfleet._io import save_png
from pitfleet.mine.grid import BLOCKED, OBSTACLE, ROAD, Terrain
from pitfleet.mine.limits import MAX_RENDER_PIXELS, MAX_RENDER_SIDE_PX
from pitfleet.mine.model import Mine
from pitfleet.mine.network import RoadNetwork
from pitfleet.mine.sites import DumpPoint, FuelBay, LoadingPoint

TERRAIN_COLOURS = {
    Terrain.ROAD: (0.80, 0.80, 0.78),
    Terrain.NORMAL: (0.86, 0.74, 0.55),
    Terrain.HILL: (0.80, 0.52, 0.25),
    Terrain.MUD: (0.45, 0.33, 0.22),
}
BLOCKED_COLOUR = (0.22, 0.24, 0.26)
OBSTACLE_COLOUR = (0.05, 0.05, 0.05)
DPI = 110
INCHES_PER_CELL = 0.28
"""a cell's side in the PNG (about 31 pixels) while the image stays within the pixel limits"""


def figure_text(text: object) -> str:
    """User-supplied text as a figure may draw it: control characters as visible escapes, ``$`` literal.

    A raw ESC or NUL in a title makes matplotlib warn about the missing glyph and print the byte to stderr;
    a pair of ``$`` would be parsed as mathtext (and a malformed one fails at draw time).
    """
    from pitfleet.console import printable

    return printable(text).replace("$", r"\$")


def figure_size(rows: int, cols: int) -> tuple[float, float]:
    """Figure size in inches for a map of ``rows`` x ``cols`` cells, within ``MAX_RENDER_PIXELS`` at ``DPI``.

    Small maps get ``INCHES_PER_CELL`` per cell (and a minimum size for the legend); a map too large for that
    is drawn with fewer pixels per cell, down to a fraction of a pixel, so the image never exceeds
    ``MAX_RENDER_PIXELS`` pixels nor ``MAX_RENDER_SIDE_PX`` on a side.
    """

    def size(per_cell: float) -> tuple[float, float]:
        return max(6.0, cols * per_cell), max(4.5, rows * per_cell + 1.2)

    side = MAX_RENDER_SIDE_PX / DPI
    per_cell = min(INCHES_PER_CELL, side / max(cols, 1), max(side - 1.2, 0.0) / max(rows, 1),
                   (MAX_RENDER_PIXELS / DPI**2 / max(rows * cols, 1)) ** 0.5)
    width, height = size(per_cell)
    while width * height * DPI**2 > MAX_RENDER_PIXELS and per_cell > 1e-6:
        per_cell *= 0.9
        width, height = size(per_cell)
    return width, height


def ascii_map(mine: Mine, markers: dict[tuple[int, int], str] | None = None) -> str:
    """The map as text, one character per cell, sites by symbol.

    Args:
        mine: the mine.
        markers: optional extra characters drawn over cells (trucks, routes), keyed by (row, col); on a graph
            mine, keyed by node cell ``(node, 0)`` and listed after the node.
    """
    if mine.network is not None:
        return _graph_text(mine, mine.network, markers or {})
    chars = np.full(mine.grid.shape, "#", dtype="<U1")
    chars[mine.grid.kind == OBSTACLE] = "*"
    chars[(mine.grid.kind == ROAD) & (mine.grid.lanes == 2)] = "."
    chars[(mine.grid.kind == ROAD) & (mine.grid.lanes == 1)] = ":"
    for site in mine.sites:
        chars[site.cell] = site.symbol
    for cell, char in (markers or {}).items():
        chars[cell] = char
    return "\n".join("".join(row) for row in chars)


def _graph_text(mine: Mine, network: RoadNetwork, markers: dict[tuple[int, int], str]) -> str:
    """A graph mine as text: one line per node (its site, its roads out with their lengths, its markers)."""
    from pitfleet.console import printable

    site_at = {site.cell[0]: site.symbol for site in mine.sites}
    roads: list[list[str]] = [[] for _ in network.nodes]
    for edge in network.edges:
        arrow = "->" if edge.one_way or network.direct_only else "--"
        roads[edge.a].append(f"{arrow} {printable(network.nodes[edge.b].name)} {edge.length_m:,.0f} m")
        if not (edge.one_way or network.direct_only):
            back = edge.back_length_m if edge.back_length_m is not None else edge.length_m
            roads[edge.b].append(f"-- {printable(network.nodes[edge.a].name)} {back:,.0f} m")
    lines = [f"road graph ({network.form} form): {len(network.nodes)} nodes, {len(network.edges)} edges"]
    for i, node in enumerate(network.nodes):
        site = f" [{site_at[i]}]" if i in site_at else ""
        extra = f"  trucks: {markers[(i, 0)]}" if (i, 0) in markers else ""
        lines.append(f"{printable(node.name)}{site}: {'; '.join(roads[i]) or 'no roads out'}{extra}")
    return "\n".join(lines)


def graph_layout(network: RoadNetwork) -> np.ndarray:
    """(nodes, 2) drawing positions: the nodes' own x and y when every node has them, else a circle."""
    if all(node.x is not None and node.y is not None for node in network.nodes):
        return np.array([[node.x, node.y] for node in network.nodes], dtype=float)
    angle = 2 * np.pi * np.arange(len(network.nodes)) / max(1, len(network.nodes))
    return np.stack([np.cos(angle), np.sin(angle)], axis=1)


def _graph_figure(mine: Mine, network: RoadNetwork, title: str | None, trucks: Sequence[tuple[float, float, str]],
                  truck_colours: dict[str, str] | None, legend_states: Sequence[str] | None) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    xy = graph_layout(network)
    span = float(max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1e-9))
    fig, ax = plt.subplots(figsize=(8, 7), dpi=DPI)
    for edge in network.edges:
        (x0, y0), (x1, y1) = xy[edge.a], xy[edge.b]
        colour = TERRAIN_COLOURS.get(Terrain(edge.terrain), (0.5, 0.5, 0.5)) if not network.direct_only else "grey"
        ax.plot([x0, x1], [y0, y1], color=colour, lw=1.0 if edge.lanes == 1 else 2.5, zorder=1,
                ls=":" if edge.lanes == 1 else "-")
        if edge.one_way or network.direct_only:
            ax.annotate("", xy=(x0 + 0.55 * (x1 - x0), y0 + 0.55 * (y1 - y0)),
                        xytext=(x0 + 0.45 * (x1 - x0), y0 + 0.45 * (y1 - y0)),
                        arrowprops={"arrowstyle": "->", "color": "black", "lw": 0.8})
    ax.scatter(xy[:, 0], xy[:, 1], s=12, c="black", zorder=2)
    styles = {LoadingPoint: ("^", "#1f77b4"), DumpPoint: ("s", "#d62728"), FuelBay: ("D", "#2ca02c")}
    for site in mine.sites:
        marker, colour = styles.get(type(site), ("*", "#9467bd"))
        x, y = xy[site.cell[0]]
        ax.scatter([x], [y], s=140, marker=marker, c=colour, edgecolors="black", linewidths=0.8, zorder=3)
        ax.annotate(figure_text(site.symbol), (x, y), xytext=(6, 6), textcoords="offset points", fontsize=9,
                    weight="bold")
    colours = truck_colours or {}
    seen: dict[int, int] = {}
    for node_r, _col, state in trucks:
        node = int(node_r)
        k = seen.get(node, 0)
        seen[node] = k + 1
        x, y = xy[node] + 0.02 * span * (k > 0) * np.array([np.cos(k * 2.4), np.sin(k * 2.4)])
        ax.scatter([x], [y], s=28, marker="o", c=colours.get(state, "yellow"), edgecolors="black",
                   linewidths=0.5, zorder=4)
    handles = [
        Line2D([], [], marker="^", ls="", color="#1f77b4", label="loading point"),
        Line2D([], [], marker="s", ls="", color="#d62728", label="dump point"),
        Line2D([], [], marker="D", ls="", color="#2ca02c", label="fuel bay"),
        Line2D([], [], marker="*", ls="", color="#9467bd", label="depot"),
        Line2D([], [], ls=":", color="grey", label="single lane"),
    ]
    present = list(dict.fromkeys(state for _, _, state in trucks)) if legend_states is None else list(legend_states)
    handles += [Line2D([], [], marker="o", ls="", color=colours.get(state, "yellow"), markeredgecolor="black",
                       label=f"truck: {state}") for state in present]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=5, fontsize=7, frameon=False)
    ax.set_title(figure_text(title or mine.name))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    return fig


def terrain_image(mine: Mine) -> np.ndarray:
    """RGB image of the grid, shape (rows, cols, 3), floats in [0, 1]."""
    grid = mine.grid
    image = np.zeros((*grid.shape, 3))
    image[grid.kind == BLOCKED] = BLOCKED_COLOUR
    image[grid.kind == OBSTACLE] = OBSTACLE_COLOUR
    for terrain, colour in TERRAIN_COLOURS.items():
        image[(grid.kind == ROAD) & (grid.terrain == int(terrain))] = colour
    return image


def render_png(
    mine: Mine,
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    trucks: Sequence[tuple[float, float, str]] = (),
    truck_colours: dict[str, str] | None = None,
) -> Path:
    """Draw the mine to a PNG: terrain colours, obstacles, single-lane cells, elevation contours and sites.

    Args:
        mine: the mine.
        path: where to write the PNG (written atomically).
        title: heading; defaults to the mine's name.
        trucks: optional (row, col, state) points drawn as trucks (the simulator passes them).
        truck_colours: colour of each truck state.

    Returns:
        The path written.
    """
    fig = mine_figure(mine, title=title, trucks=trucks, truck_colours=truck_colours)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(fig, path)


def mine_figure(
    mine: Mine,
    *,
    title: str | None = None,
    trucks: Sequence[tuple[float, float, str]] = (),
    truck_colours: dict[str, str] | None = None,
    legend_states: Sequence[str] | None = None,
) -> Any:
    """The figure :func:`render_png` saves (a matplotlib ``Figure`` on the Agg backend), left open.

    Args:
        mine: the mine.
        title: heading; defaults to the mine's name.
        trucks: optional (row, col, state) points drawn as trucks.
        truck_colours: colour of each truck state.
        legend_states: truck states the legend lists (default: those of ``trucks``); the replay passes every
            state of the shift and draws its trucks itself.

    Returns:
        The figure; a grid mine's axes draw cell (row, col) at data coordinates (x=col, y=row), a road-graph
        mine's at :func:`graph_layout`'s position of node ``row``. The caller closes it.
    """
    if mine.network is not None:
        return _graph_figure(mine, mine.network, title, trucks, truck_colours, legend_states)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    grid = mine.grid
    rows, cols = grid.shape
    fig, ax = plt.subplots(figsize=figure_size(rows, cols), dpi=DPI)
    ax.imshow(terrain_image(mine), interpolation="nearest")
    if np.ptp(grid.elevation_m) > 0:
        levels = np.linspace(grid.elevation_m.min(), grid.elevation_m.max(), 8)[1:-1]
        contours = ax.contour(grid.elevation_m, levels=levels, colors="white", linewidths=0.5, alpha=0.6)
        ax.clabel(contours, fontsize=6, fmt="%.0f m")
    single = np.argwhere((grid.kind == ROAD) & (grid.lanes == 1))
    if len(single):
        ax.scatter(single[:, 1], single[:, 0], s=4, c="white", marker="o", linewidths=0)
    styles = {LoadingPoint: ("^", "#1f77b4"), DumpPoint: ("s", "#d62728"), FuelBay: ("D", "#2ca02c")}
    for site in mine.sites:
        marker, colour = styles.get(type(site), ("*", "#9467bd"))
        r, c = site.cell
        ax.scatter([c], [r], s=110, marker=marker, c=colour, edgecolors="black", linewidths=0.8, zorder=3)
        ax.annotate(site.symbol, (c, r), xytext=(5, 5), textcoords="offset points", fontsize=8, weight="bold")
    colours = truck_colours or {}
    # Trucks sharing a cell are fanned out a little so each stays visible.
    seen: dict[tuple[float, float], int] = {}
    for truck_r, truck_c, state in trucks:
        k = seen.get((truck_r, truck_c), 0)
        seen[(truck_r, truck_c)] = k + 1
        dx, dy = 0.22 * np.cos(k * 2.4) * (k > 0), 0.22 * np.sin(k * 2.4) * (k > 0)
        ax.scatter([truck_c + dx], [truck_r + dy], s=28, marker="o", c=colours.get(state, "yellow"),
                   edgecolors="black", linewidths=0.5, zorder=4)
    handles: list[Patch | Line2D] = [
        Patch(color=colour, label=terrain.name.lower()) for terrain, colour in TERRAIN_COLOURS.items()
    ]
    handles += [Patch(color=OBSTACLE_COLOUR, label="obstacle"), Patch(color=BLOCKED_COLOUR, label="blocked")]
    handles += [
        Line2D([], [], marker="^", ls="", color="#1f77b4", label="loading point"),
        Line2D([], [], marker="s", ls="", color="#d62728", label="dump point"),
        Line2D([], [], marker="D", ls="", color="#2ca02c", label="fuel bay"),
        Line2D([], [], marker="*", ls="", color="#9467bd", label="depot"),
        Line2D([], [], marker="o", ls="", color="white", markeredgecolor="grey", label="single lane"),
    ]
    present = list(dict.fromkeys(state for _, _, state in trucks)) if legend_states is None else list(legend_states)
    handles += [Line2D([], [], marker="o", ls="", color=colours.get(state, "yellow"), markeredgecolor="black",
                       label=f"truck: {state}") for state in present]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=6, fontsize=7, frameon=False)
    ax.set_title(figure_text(title or mine.name))
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    return fig
