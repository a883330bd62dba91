"""The report of a reproduction folder: ``report.md`` and a self-contained ``report.html``, from the rows alone.

:func:`write_report` reads each suite's rows (``<suite>.jsonl``; a cell's latest attempt counts), builds one
list of blocks (headings, paragraphs, tables, figures) and writes it twice: Markdown with the figures as PNG
files in ``figures/``, and HTML with the same PNGs embedded as base64. Nothing in either depends on the clock
or the machine: the figures are drawn with matplotlib's default style and no metadata, so a rebuild from the
same rows is byte-identical.

Every number is a mean with the half-width of its 95% t confidence interval, ``value ± half-width``, over
shift seeds (and test sets) and, for the learned methods, over training seeds where there are several
(each training seed's mean first, then the interval over seeds; a learned method's paired difference takes the
wider of that interval and the pooled one over its shifts); ``± n/a`` marks a single value.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pitfleet.errors import PitfleetError
from pitfleet.experiments.stats import mean_ci

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
FIGURES = "figures"
REPLAY_NAMES = ("replay.gif", "replay.mp4")
"""a replay of one shift in the folder, linked from the report (``pitfleet simulate --replay``)"""
NAMES = {"qmix": "QMIX", "qmix_gmm": "GMM-QMIX", "vdn": "VDN", "dqn": "DQN"}
SATURATION_GAIN = 0.05
"""the fleet-size sweep's saturation point: the smallest fleet after which one more step of trucks adds less
than this share of tons"""


# -- rows ------------------------------------------------------------------------------------------------------


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of one suite file, the latest attempt of each cell, in file order.

    Every row is checked by :func:`pitfleet.experiments.reproduce.check_rows` (the validator of ``--resume``).

    Raises:
        PitfleetError: a damaged, cut-off or foreign row, or an empty file (one line naming file, line and field).
    """
    from pitfleet.experiments.reproduce import check_rows

    if not path.is_file():
        return []
    latest: dict[str, dict[str, Any]] = {}
    for row in check_rows(path, path.stem):
        name = row["cell"]
        if name not in latest or row["attempt"] >= latest[name]["attempt"]:
            latest[name] = row
    return list(latest.values())


# -- blocks ----------------------------------------------------------------------------------------------------


TITLE = "pitfleet reproduce: report"
"""the report's heading and HTML title (how a report.md or report.html already there is known as one)"""


@dataclass
class Figure:
    name: str
    caption: str
    png: bytes


@dataclass
class Doc:
    """The report as blocks, rendered to Markdown and HTML."""

    blocks: list[tuple[str, Any]] = field(default_factory=list)
    figures: int = 0

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def bullets(self, items: Sequence[str]) -> None:
        if items:
            self.blocks.append(("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]], caption: str = "") -> None:
        if caption:
            self.p(caption)
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def figure(self, name: str, caption: str, png: bytes | None) -> None:
        if png is None:
            return
        self.figures += 1
        self.blocks.append(("fig", Figure(name, f"Figure {self.figures}: {caption}", png)))

    def markdown(self) -> str:
        out: list[str] = []
        for kind, value in self.blocks:
            if kind == "h":
                out += ["#" * value[0] + " " + value[1], ""]
            elif kind == "p":
                out += [value, ""]
            elif kind == "ul":
                out += [f"- {item}" for item in value] + [""]
            elif kind == "table":
                header, rows = value
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|")
                out += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("")
            else:
                out += [f"![{value.caption}]({FIGURES}/{value.name}.png)", "", f"*{value.caption}*", ""]
        return "\n".join(out).rstrip() + "\n"

    def html(self, title: str) -> str:
        e = html.escape
        out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', f"<title>{e(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:70em;margin:auto;padding:1em;line-height:1.4}"
               "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 6px}"
               "td{text-align:right}td:first-child{text-align:left}figure{margin:1em 0}img{max-width:100%}"
               "figcaption{font-style:italic}</style>", "</head><body>"]
        for kind, value in self.blocks:
            if kind == "h":
                out.append(f"<h{value[0]}>{_inline(value[1])}</h{value[0]}>")
            elif kind == "p":
                out.append(f"<p>{_inline(value)}</p>")
            elif kind == "ul":
                out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in value) + "</ul>")
            elif kind == "table":
                header, rows = value
                out.append("<table><thead><tr>" + "".join(f"<th>{_inline(h)}</th>" for h in header)
                           + "</tr></thead><tbody>")
                out += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rows]
                out.append("</tbody></table>")
            else:
                data = base64.b64encode(value.png).decode("ascii")
                out.append(f'<figure><img alt="{e(value.caption)}" src="data:image/png;base64,{data}">'
                           f"<figcaption>{e(value.caption)}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out) + "\n"


def _inline(text: str) -> str:
    """Markdown's ``code``, **bold** and [links](x) as HTML (the few the report uses), the rest escaped."""
    import re

    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", out)
    # a link only into the report's folder (a relative path, no scheme): never javascript: or another site
    return re.sub(r"\[([^\]]+)\]\(([^)\s:]+)\)", r'<a href="\2">\1</a>', out)


# -- numbers ---------------------------------------------------------------------------------------------------


def pm(mean: float | None, half: float | None, fmt: str = ",.0f") -> str:
    """``value ± half-width`` (``± n/a`` for a single value; ``-`` for no value)."""
    if mean is None or not math.isfinite(mean):
        return "-"
    text = format(mean, fmt)
    return text + (f" ± {format(half, fmt.lstrip('+'))}" if half is not None and math.isfinite(half) else " ± n/a")


def ci(values: Iterable[float | None]) -> tuple[float, float]:
    """Mean and 95% half-width of the values given (None and NaN left out)."""
    return mean_ci([v for v in values if v is not None])


def _kpi(rows: Sequence[Mapping[str, Any]], name: str) -> list[float]:
    return [float(r[name]) for r in rows if r.get(name) is not None]


def _mine_label(label: str) -> str:
    """A shift row's ``mine`` is already its label (:attr:`Rows.labels`, set by :func:`_shift_rows`)."""
    return label


def _file_name(text: str) -> str:
    """``text`` as one file name (a figure's): path separators and odd characters as ``_``."""
    import re

    return re.sub(r"[^A-Za-z0-9._-]", "_", text)


# -- figures ---------------------------------------------------------------------------------------------------


def _legend(ax: Any, **style: Any) -> None:
    """A legend when something drawn has a label (partial rows may leave an axis empty: no warning then)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**style)


def _plot(draw: Callable[[Any], None], size: tuple[float, float] = (7.0, 3.6), ncols: int = 1) -> bytes:
    """A PNG drawn by ``draw(axes)``: default style, fixed size and dpi, no metadata (byte-identical rebuilds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.style.context("default"), matplotlib.rc_context({"svg.hashsalt": "pitfleet", "font.size": 8}):
        fig, axes = plt.subplots(1, ncols, figsize=size, dpi=100, squeeze=False)
        draw(axes[0] if ncols > 1 else axes[0][0])
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        plt.close(fig)
    return buf.getvalue()


# -- the report ------------------------------------------------------------------------------------------------


@dataclass
class Rows:
    """Every suite's rows (latest attempts), ok and failed apart."""

    ok: dict[str, list[dict[str, Any]]]
    failed: list[dict[str, Any]]
    revisions: list[str]
    budget: str
    labels: dict[str, str] = field(default_factory=dict)
    """mine spec -> the label that tells it apart from the others (:func:`~pitfleet.experiments.suites.\
mine_labels`)"""


def load(root: Path) -> Rows:
    """The rows of a reproduction folder.

    Raises:
        PitfleetError: the folder holds no suite rows.
    """
    from pitfleet.experiments.suites import SUITES

    ok: dict[str, list[dict[str, Any]]] = {}
    failed: list[dict[str, Any]] = []
    revisions: set[str] = set()
    budgets: set[str] = set()
    found = False
    for suite in SUITES:
        path = root / f"{suite}.jsonl"
        if not path.is_file():
            continue
        found = True
        for row in read_rows(path):
            revisions.add(str(row.get("revision")))
            budgets.add(str(row["params"]["budget"]))
            (ok.setdefault(suite, []) if row.get("status") == "ok" else failed).append(row)
    if len(budgets) > 1:
        raise PitfleetError(f"DIR: {root} mixes rows of budgets {', '.join(sorted(budgets))}; keep one "
                            "reproduction's rows in a folder")
    if not found:
        raise PitfleetError(f"DIR: {root} holds no rows of pitfleet reproduce (no <suite>.jsonl); give the --out "
                            "folder of a reproduction")
    from pitfleet.experiments.suites import mine_labels

    specs = sorted({str(r["params"]["mine"]) for rs in ok.values() for r in rs if r["params"].get("kind") == "shift"
                    and r["params"].get("mine") is not None})
    return Rows(ok, failed, sorted(revisions), ", ".join(sorted(budgets)), mine_labels(specs))


def build(root: Path) -> Doc:
    """The report of a reproduction folder, as blocks."""
    rows = load(root)
    doc = Doc()
    doc.h(1, TITLE)
    doc.p(f"Budget `{rows.budget}`; rows of revision {', '.join(f'`{r}`' for r in rows.revisions)}. Rebuilt from "
          "the rows alone by `pitfleet report DIR`. Every number is `mean ± half-width` of its 95% confidence "
          "interval (over shift seeds and test sets; for learned methods over training seeds where there are "
          "several, and for a learned method's paired difference the wider of that interval and the pooled one "
          "over its shifts); `± n/a` is a single value. **Task completion** is the share of the LP upper bound's "
          "tons a shift delivered (tons delivered / `upper_bound_tons`).")
    _summary(doc, rows)
    _training(doc, rows)
    _learning(doc, rows)
    _utilisation(doc, rows)
    _scaling(doc, rows)
    _test_sets(doc, rows)
    _curves(doc, rows)
    _gmm(doc, rows)
    _robustness(doc, rows)
    _fleet(doc, rows)
    _fuel(doc, rows)
    _replay(doc, root)
    _failures(doc, rows)
    return doc


SECTIONS: dict[str, Callable[[Doc, Rows], None]] = {}
"""the report's sections by name, as a page of docs/results may show one (:func:`section_markdown`); filled below"""


def section_markdown(root: Path, section: str = "summary", claims: bool = False,
                     figures: str = FIGURES) -> tuple[list[str], list[str], list[str]]:
    """One section of a reproduction folder's report (without its heading) as Markdown lines.

    Args:
        root: a reproduction folder.
        section: a name of :data:`SECTIONS`.
        claims: for ``summary``: also the statements on the paper's claims that follow the table in the report.
        figures: the path the figures' links start with (the report's own: ``figures``).

    Returns:
        The lines, the revisions of the folder's rows, and the file names of the section's figures (in
        ``root/figures/``, as ``pitfleet report`` writes them).

    Raises:
        PitfleetError: an unknown section; the folder holds no rows, or damaged ones.
    """
    if section not in SECTIONS:
        raise PitfleetError(f"section={section!r} is not a section of the report; use one of "
                            f"{', '.join(SECTIONS)}")
    rows = load(root)
    doc = Doc()
    if section == "summary":
        _summary(doc, rows, claims)
    else:
        SECTIONS[section](doc, rows)
    kept: list[tuple[str, Any]] = []
    names: list[str] = []
    for kind, value in doc.blocks:
        if kind == "h" and value[0] <= 2:
            continue
        if kind == "fig":
            caption = value.caption.split(": ", 1)[1]  # without the report's own "Figure N: "
            names.append(f"{value.name}.png")
            kind, value = "p", f"![{caption}]({figures}/{value.name}.png)\n\n*{caption}*"
        kept.append((kind, value))
    doc.blocks = kept
    text = doc.markdown().rstrip("\n")
    return (text.split("\n") if text else []), rows.revisions, names


def check_report_paths(root: Path, who: str = "DIR") -> None:
    """Refuse a folder that cannot be written, a folder or a file not of this report's where a file of the report
    goes, or a file where its figures folder goes (``reproduce`` checks this before its first cell, so a run does
    not end refused).

    Raises:
        PitfleetError: one line naming the path, ``who`` (the flag) first.
    """
    import os

    if root.is_dir() and not os.access(root, os.W_OK | os.X_OK):  # a read-only mount, or someone else's folder
        raise PitfleetError(f"{who}: {root} is not writable; give a folder you can write to")
    folder = root / FIGURES
    if folder.exists() and not folder.is_dir():
        raise PitfleetError(f"{who}: {folder} is a file, where the report's figures folder goes; move it away")
    for name, mark in ((REPORT_MD, f"# {TITLE}"), (REPORT_HTML, f"<title>{TITLE}</title>")):
        path = root / name
        if path.is_dir():
            raise PitfleetError(f"{who}: {path} is a folder, where the report's file goes; move it away")
        if path.is_file():
            with path.open("rb") as handle:
                head = handle.read(1024)
            if mark.encode() not in head:  # someone else's file: not overwritten
                raise PitfleetError(f"{who}: {path} is not a report of pitfleet reproduce; move it away, or give "
                                    "another folder")


def write_report(root: str | Path) -> Path:
    """Write ``report.md``, ``report.html`` and ``figures/`` into a reproduction folder; the HTML's path."""
    from pitfleet._io import atomic_write_bytes, atomic_write_text

    root = Path(root)
    check_report_paths(root)
    folder = root / FIGURES
    doc = build(root)
    folder.mkdir(exist_ok=True)
    for kind, value in doc.blocks:
        if kind == "fig":
            atomic_write_bytes(folder / f"{value.name}.png", value.png)
    atomic_write_text(root / REPORT_MD, doc.markdown())
    atomic_write_text(root / REPORT_HTML, doc.html(TITLE))
    return root / REPORT_HTML


# -- the sections ----------------------------------------------------------------------------------------------


def _shift_rows(rows: Rows, suite: str) -> list[dict[str, Any]]:
    return [{**r["kpis"], "mine": rows.labels.get(str(r["params"].get("mine")), r["kpis"].get("mine")),
             "fault_scale": r["params"].get("fault_scale", 1.0)} for r in rows.ok.get(suite, [])]


@dataclass
class Method:
    """One method on one training grid: its shifts per training seed (a heuristic has one 'seed')."""

    name: str
    learned: bool
    by_seed: dict[int, list[dict[str, Any]]]

    def shifts(self) -> list[dict[str, Any]]:
        return [s for seed in sorted(self.by_seed) for s in self.by_seed[seed]]

    def stat(self, kpi: str) -> tuple[float, float]:
        """Mean and half-width: over training seeds' means when there are several, else over shifts."""
        if self.learned and len(self.by_seed) > 1:
            return ci(float(np.mean(_kpi(v, kpi))) if _kpi(v, kpi) else None for v in self.by_seed.values())
        return ci(_kpi(self.shifts(), kpi))

    def diff(self, other: Method, kpi: str = "tons_delivered") -> tuple[float, float]:
        """Paired difference to another method on the same (test set, seed) shifts; for a learned method of
        several training seeds, the mean of the seeds' mean differences with the wider of two half-widths: the
        t-interval over seeds and the pooled interval over every seed's shifts (seeds that act alike give a
        seed interval of 0, which says nothing of the shifts' spread)."""
        base = {(s["test_set"], s["seed"]): s[kpi] for s in other.shifts() if s.get(kpi) is not None}
        per_seed = []
        pooled = []
        for shifts in self.by_seed.values():
            d = [s[kpi] - base[(s["test_set"], s["seed"])] for s in shifts
                 if s.get(kpi) is not None and (s["test_set"], s["seed"]) in base]
            pooled += d
            if d:
                per_seed.append(float(np.mean(d)))
        if not (self.learned and len(per_seed) > 1):
            return ci(pooled)
        (mean, seed_half), (_, pooled_half) = ci(per_seed), ci(pooled)
        return mean, max(seed_half, pooled_half)


def _training_methods(rows: Rows) -> dict[str, dict[int | str, dict[str, Method]]]:
    """where (difficulty-trucks) -> length ("level" for heuristics) -> method name -> Method."""
    out: dict[str, dict[int | str, dict[str, Method]]] = {}
    for r in rows.ok.get("training", []):
        p = r["params"]
        where = f"{p['difficulty']}-{p['trucks']}"
        if p["kind"] == "final":  # the test-set grid's evaluation (Fig. 8), not the training grid's
            continue
        if p["kind"] == "level":
            out.setdefault(where, {}).setdefault("level", {})[p["policy"]] = Method(p["policy"], False,
                                                                                    {0: r["shifts"]})
        else:
            for ev in r["evaluations"]:
                methods = out.setdefault(where, {}).setdefault(int(ev["length"]), {})
                name = NAMES.get(p["algo"], p["algo"])
                methods.setdefault(name, Method(name, True, {})).by_seed[int(p["seed"])] = ev["shifts"]
    return out


def _best(methods: Iterable[Method], kpi: str = "tons_delivered") -> Method | None:
    ranked = sorted(methods, key=lambda m: (-m.stat(kpi)[0], m.name))
    return ranked[0] if ranked else None


def _study(rows: Rows) -> Any:
    """The learning suite's study report (:func:`pitfleet.experiments.learning.report_from_rows`), or None."""
    results = rows.ok.get("learning", [])
    if not results:
        return None
    from pitfleet.experiments.learning import report_from_rows

    return report_from_rows(results)


def _learning(doc: Doc, rows: Rows) -> None:
    from pitfleet.experiments import learning

    study = _study(rows)
    if study is None:
        return
    doc.h(2, "Learning study: learned dispatchers against the best heuristic")
    doc.p(learning.protocol_line(study.protocol) + " Each learner's tons are the mean ± standard deviation over "
          "its training seeds (`best` is the checkpoint its selection-grid evaluations picked, `last` the last); "
          "Δ is the t-interval over training seeds of each seed's mean paired difference to the cell's best "
          "heuristic, with the pooled shift-level paired interval beside it; each heuristic's tons carry their "
          "95% CI over shifts. `> -1%`: the interval lies above -1% of the best heuristic's tons (not worse); "
          "`> 0`: it lies above zero (beats it); one training seed gives no interval (`n/a`). Rebuilt from the "
          "learning suite's rows (`scripts/learning_study.py report DIR/learning` prints the same tables).")
    if not study.cells:
        doc.p("No cell of the study has its heuristics' rows yet.")
    for cell in study.cells:
        heading, about = learning.cell_heading(cell)
        doc.h(3, heading)
        doc.table(list(learning.CELL_HEADER), learning.cell_table(cell), about)
        if cell.incomplete:
            doc.p(f"Left out (rows incomplete): {', '.join(cell.incomplete)}.")
        if cell.quality_times:
            doc.table(list(learning.QUALITY_HEADER), learning.quality_table(cell), learning.quality_caption(cell))


def _study_summary(rows: Rows) -> tuple[list[list[str]], list[str], set[str]]:
    """The learning study's rows of the summary table (one per cell with a learner), its statements, and the
    difficulties those rows cover (where they replace the training suite's row)."""
    study = _study(rows)
    if study is None:
        return [], [], set()
    by_cell: dict[str, list[dict[str, Any]]] = {}
    for r in rows.ok.get("learning", []):
        by_cell.setdefault(str(r["params"]["cell"]), []).append(r)
    table, statements = [], []
    studied: set[str] = set()
    for cell in study.cells:
        best_learners = sorted((r for r in cell.learners if r.checkpoint == "best"), key=lambda r: (-r.tons, r.recipe))
        results = by_cell.get(cell.cell, [])
        heur_rows = [s for r in results if r["params"]["item"] == "heuristics" for s in r["rows"]["report"]]
        if not best_learners:
            continue
        top = best_learners[0]
        label = f"`{top.recipe}` (best.pt, {len(top.seeds)} seed{'s' if len(top.seeds) != 1 else ''})"
        if top.tons > cell.best_tons:
            name, tons = label, ci(top.seed_tons)
            per_seed: dict[int, list[float]] = {}
            for r in results:
                if (r["params"]["item"] == "run" and r["params"]["recipe"] == top.recipe
                        and int(r["params"]["seed"]) in top.seeds):  # the seeds whose rows are complete
                    per_seed[int(r["params"]["seed"])] = [s["tons_delivered"] / s["upper_bound_tons"]
                                                          for s in r["rows"] if s.get("checkpoint") == "best"]
            tc = ci([float(np.mean(v)) for v in per_seed.values() if v]) if len(per_seed) > 1 else \
                ci([x for v in per_seed.values() for x in v])
        else:
            best = next(h for h in cell.heuristics if h["policy"] == cell.best_heuristic)
            name, tons = f"`{cell.best_heuristic}`", (float(best["tons"]), float(best["ci"]))
            tc = ci(s["tons_delivered"] / s["upper_bound_tons"] for s in heur_rows
                    if s["policy"] == cell.best_heuristic)
        studied.add(cell.cell.split("-")[0])
        table.append([f"{cell.cell} (learning study)", name, pm(*tons),
                      f"{pm(top.diff, top.diff_ci, '+,.0f')} ({pm(top.diff_pct, top.diff_ci_pct, '+.2f')} %): "
                      f"{label} vs best heuristic `{cell.best_heuristic}`",
                      pm(100 * tc[0], 100 * tc[1], ".1f") + " %"])
        for row in best_learners:
            statements.append(
                f"{cell.cell} (learning study): `{row.recipe}` (best.pt) minus `{cell.best_heuristic}` = "
                f"{pm(row.diff, row.diff_ci, '+,.0f')} t per shift ({pm(row.diff_pct, row.diff_ci_pct, '+.2f')} %); "
                f"*not worse than the best heuristic* (interval above -1 %, issue 13's bar) {_bar(row.not_worse)}"
                f"; *beats the best heuristic* (interval above 0, the paper's central claim) {_bar(row.beats)}"
                + _pooled_note(row, cell.best_tons) + ".")
    return table, statements, studied


def _pooled_note(row: Any, best_tons: float) -> str:
    """Where the pooled shift-level interval gives another verdict than the interval over training seeds, the
    pooled interval and its verdicts (a seed interval of 0 says nothing of the shifts' spread)."""
    if row.not_worse is None or not (best_tons > 0 and math.isfinite(row.pooled_ci)):
        return ""
    from pitfleet.experiments.learning import NOT_WORSE_PCT

    low = row.pooled - row.pooled_ci
    not_worse, beats = bool(low > NOT_WORSE_PCT / 100.0 * best_tons), bool(low > 0)
    if (not_worse, beats) == (row.not_worse, row.beats):
        return ""
    pct = 100.0 / best_tons
    return (f" by that interval; by the pooled interval over {row.pairs} shifts "
            f"({pm(row.pooled, row.pooled_ci, '+,.0f')} t, {pm(row.pooled * pct, row.pooled_ci * pct, '+.2f')} %) "
            f"*not worse* {_bar(not_worse)} and *beats* {_bar(beats)}")


def _bar(value: bool | None) -> str:
    """A verdict of the learning study's bar as the summary states it."""
    return "is not shown (one training seed, no interval)" if value is None else ("holds" if value else
                                                                                  "does not hold")


def _summary(doc: Doc, rows: Rows, claims: bool = True) -> None:
    doc.h(2, "Summary")
    table, statements, studied = _study_summary(rows)
    replaced = []
    for where, lengths in sorted(_training_methods(rows).items()):
        heur = list(lengths.get("level", {}).values())
        learned_lengths = sorted(k for k in lengths if k != "level")
        if not heur:
            continue
        top = int(learned_lengths[-1]) if learned_lengths else None
        learned = list(lengths.get(top, {}).values()) if top is not None else []
        best_h = _best(heur)
        best = _best(heur + learned)
        assert best_h is not None and best is not None
        if best is best_h:
            second = _best([m for m in heur if m is not best_h])
            margin = best_h.diff(second) if second else (math.nan, math.nan)
            vs = f"next heuristic `{second.name}`" if second else "-"
        else:
            margin, vs = best.diff(best_h), f"best heuristic `{best_h.name}`"
        statements += _claims(where, heur, learned, best_h, top)
        if where.split("-")[0] in studied:  # the learning study's row is the verdict for this difficulty
            replaced.append(where)
            continue
        tc = best.stat("task_completion")
        table.append([where, f"`{best.name}`" + (f" ({top:,} steps)" if best.learned else ""),
                      pm(*best.stat("tons_delivered")), f"{pm(*margin, '+,.0f')} vs {vs}",
                      pm(100 * tc[0], 100 * tc[1], ".1f") + " %"])
    for mine, shifts in _by(_shift_rows(rows, "dispatchers"), "mine").items():
        per = _by(shifts, "policy")
        means = sorted(((ci(_kpi(v, "tons_delivered"))[0], k) for k, v in per.items()), key=lambda x: (-x[0], x[1]))
        if len(means) < 2:
            continue
        best_name, second = means[0][1], means[1][1]
        d = _paired(per[best_name], per[second])
        tc = ci(_kpi(per[best_name], "task_completion"))
        table.append([f"{_mine_label(mine)} (dispatchers)", f"`{best_name}`", pm(*ci(_kpi(per[best_name],
                      "tons_delivered"))), f"{pm(*d, '+,.0f')} vs next heuristic `{second}`",
                      pm(100 * tc[0], 100 * tc[1], ".1f") + " %"])
    if not table:
        doc.p("No rows of the dispatchers, training or learning suites yet.")
        return
    doc.table(["where", "best method", "tons per shift", "margin (t per shift)", "task completion"], table,
              "Per mine (difficulty-trucks for the training suite's grid, where the learned methods are evaluated "
              "at their longest training), the method of most tons, its paired margin over the best heuristic "
              "(or, when a heuristic is best, over the next one) on the same shifts; for a cell of the learning "
              "study, the margin of its best learner (best.pt, t-interval over training seeds) over the cell's "
              "best heuristic, whichever delivers more:")
    if replaced:
        doc.p(f"The learning study's row stands for its difficulties; the training suite's shorter runs on "
              f"{', '.join(replaced)} are in its own section" + (" (the claims below name the steps they were "
                                                                  "trained for)." if claims else "."))
    if not claims:
        return
    if statements:
        doc.p("Where the paper's claims hold here, and where they do not:")
        doc.bullets(statements)
    scaling = rows.ok.get("scaling", [])
    if scaling:
        faster = _scaling_claim(scaling)
        if faster:
            doc.bullets([faster])


def _claims(where: str, heur: list[Method], learned: list[Method], best_h: Method, top: int | None) -> list[str]:
    out = []
    by = {m.name: m for m in learned}
    gmm, qmix = by.get("GMM-QMIX"), by.get("QMIX")
    if gmm is not None:
        d, h = gmm.diff(best_h, "task_completion")
        verdict = "holds" if d - h > 0 else ("does not hold" if d + h < 0 else _unshown(d, h))
        out.append(f"{where}: *GMM-QMIX outperforms the traditional approaches, with higher task completion* "
                   f"{verdict} here: GMM-QMIX after {top:,} steps minus `{best_h.name}` = "
                   f"{pm(100 * d, 100 * h, '+.1f')} points of task completion.")
        wait = gmm.diff(best_h, "wait_min_per_cycle")
        verdict = "holds" if wait[0] + wait[1] < 0 else ("does not hold" if wait[0] - wait[1] > 0 else
                                                         _unshown(*wait))
        out.append(f"{where}: *GMM-QMIX reduces non-working waiting time* {verdict} here: "
                   f"{pm(wait[0], wait[1], '+.2f')} min of waiting per cycle against `{best_h.name}`.")
    if gmm is not None and qmix is not None:
        d, h = gmm.diff(qmix)
        verdict = ("GMM-QMIX delivers more" if d - h > 0 else "QMIX delivers more" if d + h < 0 else
                   "no difference is shown")
        out.append(f"{where}: GMM-QMIX against QMIX: {pm(d, h, '+,.0f')} t per shift ({verdict}).")
    for name in ("auction", "adaptive_routing"):
        other = next((m for m in heur if m.name == name), None)
        if qmix is not None and other is not None:
            d, h = qmix.diff(other)
            verdict = "holds" if d - h > 0 else "does not hold" if d + h < 0 else _unshown(d, h)
            out.append(f"{where}: *QMIX does better than `{name}`* {verdict} here: {pm(d, h, '+,.0f')} t per shift.")
    return out


def _unshown(d: float, h: float) -> str:
    """Why a paired difference shows neither way: none at all, a single value, or a CI that straddles 0."""
    if d == 0 and (h == 0 or not math.isfinite(h)):
        return "is not shown (no difference: both give the same results)"
    if not math.isfinite(h):
        return "is not shown (a single paired value, no confidence interval)"
    return "is not shown (the CI straddles 0)"


def _scaling_claim(scaling: list[dict[str, Any]]) -> str:
    pairs: dict[tuple[str, int], dict[str, float]] = {}
    for r in scaling:
        p = r["params"]
        pairs.setdefault((p["difficulty"], p["trucks"]), {})[p["algo"]] = r["train_ms_per_step"]
    faster = [k for k, v in pairs.items() if len(v) == 2 and v["qmix_gmm"] < v["qmix"]]
    full = [k for k, v in pairs.items() if len(v) == 2]
    if not full:
        return ""
    verdict = "holds" if len(faster) == len(full) else ("does not hold" if not faster else "holds only partly")
    return (f"*GMM-QMIX reduces training time* {verdict} here: it trains faster per env step at {len(faster)} of "
            f"{len(full)} (difficulty, fleet size) points of the scaling suite (one measurement each, on a shared "
            "machine).")


def _by(rows: Iterable[dict[str, Any]], key: str) -> dict[Any, list[dict[str, Any]]]:
    out: dict[Any, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(r[key], []).append(r)
    return out


def _paired(a: list[dict[str, Any]], b: list[dict[str, Any]], kpi: str = "tons_delivered") -> tuple[float, float]:
    base = {(r["test_set"], r["seed"]): r[kpi] for r in b if r.get(kpi) is not None}
    return ci(r[kpi] - base[(r["test_set"], r["seed"])] for r in a
              if r.get(kpi) is not None and (r["test_set"], r["seed"]) in base)


def _training(doc: Doc, rows: Rows) -> None:
    methods = _training_methods(rows)
    if not methods:
        return
    doc.h(2, "Learning: return, waiting and task completion (the paper's Fig. 2 and Table 1)")
    train_rows = [r for r in rows.ok.get("training", []) if r["params"]["kind"] == "train"]
    for where, lengths in sorted(methods.items()):
        levels = lengths.get("level", {})
        mine_rows = [r for r in train_rows if f"{r['params']['difficulty']}-{r['params']['trucks']}" == where]

        def draw(axes: Any, mine_rows: list[dict[str, Any]] = mine_rows, lengths: Any = lengths,
                 levels: dict[str, Method] = levels) -> None:
            left, right = axes
            for algo in sorted({r["params"]["algo"] for r in mine_rows}):
                curves = [r["curves"] for r in mine_rows if r["params"]["algo"] == algo]
                x, mean, half = _band(curves, "episodes", "return")
                left.errorbar(x, mean, yerr=np.nan_to_num(half), label=NAMES.get(algo, algo), capsize=2)
                steps = sorted(k for k in lengths if k != "level")
                stats = [lengths[s][NAMES.get(algo, algo)].stat("tons_delivered") for s in steps
                         if NAMES.get(algo, algo) in lengths[s]]
                right.errorbar(steps[:len(stats)], [s[0] for s in stats], yerr=[np.nan_to_num(s[1]) for s in stats],
                               marker="o", capsize=2, label=NAMES.get(algo, algo))
            for i, (name, m) in enumerate(sorted(levels.items())):
                right.axhline(m.stat("tons_delivered")[0], color=f"C{(i + 4) % 10}", lw=0.8, ls="--", label=name)
            left.set_xlabel("training episodes")
            left.set_ylabel("episode return")
            _legend(left, fontsize=6)
            right.set_xlabel("training env steps")
            right.set_ylabel("tons per evaluation shift")
            _legend(right, fontsize=5, ncol=2)

        seeds = sorted({r["params"]["seed"] for r in mine_rows})
        doc.figure(f"training-{where}", f"{where}: left, training-episode return against episodes (mean ± 95% CI "
                   f"over {len(seeds)} training seed(s) per point); right, greedy evaluation tons of each learner's "
                   "checkpoint at each training length (mean ± CI), each dispatcher's level on the same shifts as a "
                   "dashed line.", _plot(draw, (9.0, 3.6), 2))
        table = []
        for key in [k for k in lengths if k != "level"]:
            for name, m in sorted(lengths[key].items()):
                table.append(_table1_row(f"{name} @ {key:,} steps", m))
        for name, m in sorted(levels.items(), key=lambda x: -x[1].stat("tons_delivered")[0]):
            table.append(_table1_row(f"`{name}`", m))
        doc.table(["method", "tons", "waiting, min per cycle", "task completion, %", "cycles"], table,
                  f"{where}: waiting and task completion at each training length, and every dispatcher on the same "
                  "shifts (the paper's Table 1):")


def _table1_row(label: str, m: Method) -> list[str]:
    tc = m.stat("task_completion")
    return [label, pm(*m.stat("tons_delivered")), pm(*m.stat("wait_min_per_cycle"), ".2f"),
            pm(100 * tc[0], 100 * tc[1], ".1f"), pm(*m.stat("cycles"), ".1f")]


def _band(curves: list[dict[str, Any]], x_name: str, y_name: str) -> tuple[list[float], list[float], list[float]]:
    """Mean and CI of a metric over runs, at the episode counts of the first run (nearest earlier point)."""
    series = []
    for c in curves:
        xs = dict((s, v) for s, v in c.get(x_name, []))
        pts = [(xs[s], v) for s, v in c.get(y_name, []) if s in xs]
        if pts:
            series.append(pts)
    if not series:
        return [], [], []
    grid = [x for x, _ in series[0]]
    mean, half = [], []
    for x in grid:
        values = []
        for pts in series:
            before = [v for px, v in pts if px <= x]
            if before:
                values.append(before[-1])
        m, h = ci(values)
        mean.append(m)
        half.append(h)
    return grid, mean, half


def _utilisation(doc: Doc, rows: Rows) -> None:
    shifts = _shift_rows(rows, "dispatchers")
    methods = _training_methods(rows)
    if not shifts and not methods:
        return
    doc.h(2, "Resource utilisation (the paper's Table 2)")
    header = ["method", "truck utilisation, %", "shovel utilisation, %", "match factor (observed)"]
    for mine, mine_rows in _by(shifts, "mine").items():
        table = []
        for policy, p_rows in sorted(_by(mine_rows, "policy").items()):
            t, s = ci(_kpi(p_rows, "truck_utilisation")), ci(_kpi(p_rows, "shovel_utilisation"))
            table.append([f"`{policy}`", pm(100 * t[0], 100 * t[1], ".1f"), pm(100 * s[0], 100 * s[1], ".1f"),
                          pm(*ci(_kpi(p_rows, "match_factor_observed")), ".2f")])
        n = len({(r["test_set"], r["seed"]) for r in mine_rows})
        doc.table(header, table, f"{_mine_label(mine)}: every dispatcher over {n} shifts (dispatchers suite):")
    for where, lengths in sorted(methods.items()):
        steps = sorted(k for k in lengths if k != "level")
        if not steps:
            continue
        table = []
        for name, m in sorted(lengths[steps[-1]].items()):
            t, s = m.stat("truck_utilisation"), m.stat("shovel_utilisation")
            table.append([f"{name} @ {steps[-1]:,} steps", pm(100 * t[0], 100 * t[1], ".1f"),
                          pm(100 * s[0], 100 * s[1], ".1f"), pm(*m.stat("match_factor_observed"), ".2f")])
        doc.table(header, table, f"{where}: the learned methods at their longest training (training suite):")


def _scaling(doc: Doc, rows: Rows) -> None:
    scaling = rows.ok.get("scaling", [])
    if not scaling:
        return
    doc.h(2, "Scaling with fleet size (the paper's Figs. 3-5 and 7)")
    table = []
    for r in sorted(scaling, key=lambda r: (r["params"]["difficulty"], r["params"]["trucks"], r["params"]["algo"])):
        p = r["params"]
        table.append([f"{NAMES[p['algo']]} {p['difficulty']}", str(p["trucks"]),
                      pm(r["train_ms_per_step"], r.get("train_ms_per_step_ci"), ".2f"),
                      pm(r["infer_mean_ms"], r.get("infer_mean_ms_ci"), ".3f"), f"{r['infer_p95_ms']:.3f}",
                      f"{r['cpu_pct']:.0f}" if r.get("cpu_pct") is not None else "-", f"{r['peak_rss_mb']:.0f}"])

    def draw(axes: Any) -> None:
        panels = (("train_ms_per_step", "training ms per env step"), ("infer_mean_ms", "decision latency, mean ms"),
                  ("infer_p95_ms", "decision latency, p95 ms"), ("peak_rss_mb", "peak memory, MB"))
        for ax, (kpi, label) in zip(axes, panels, strict=True):
            for (algo, difficulty), group in sorted(_by_pair(scaling).items()):
                group.sort(key=lambda r: r["params"]["trucks"])
                ax.plot([r["params"]["trucks"] for r in group], [r[kpi] for r in group], marker="o",
                        label=f"{NAMES[algo]} {difficulty}")
            ax.set_xscale("log")
            ax.set_xlabel("trucks")
            ax.set_ylabel(label)
        _legend(axes[0], fontsize=6)

    steps = sorted({r["params"]["steps"] for r in scaling})
    doc.figure("scaling", f"Training time per env step, fleet-decision latency (mean and p95 of one forward pass "
               f"for the whole fleet) and peak memory against fleet size, QMIX against GMM-QMIX; each point one "
               f"training run of {', '.join(map(str, steps))} env steps on one core of a shared machine.",
               _plot(draw, (11.0, 3.0), 4))
    doc.table(["method", "trucks", "train ms per step", "inference mean ms", "inference p95 ms", "CPU % of one core",
               "peak MB"], table, "The scaling suite (train ms per step over training rounds, inference mean over "
              "decisions; p95, CPU and memory are single measurements of one run; timings on a shared machine are "
              "noisy):")


def _by_pair(scaling: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in scaling:
        out.setdefault((r["params"]["algo"], r["params"]["difficulty"]), []).append(r)
    return out


def _final_methods(rows: Rows) -> dict[tuple[str, Any], list[Method]]:
    """(difficulty, trucks) -> the learners' final checkpoints on the test-set grid, each a Method over its
    training seeds (the training suite's ``final`` cells), in :data:`NAMES` order."""
    found: dict[tuple[str, Any], dict[str, Method]] = {}
    for r in rows.ok.get("training", []):
        p = r["params"]
        if p["kind"] != "final":
            continue
        name = NAMES.get(p["algo"], p["algo"])
        methods = found.setdefault((str(p["difficulty"]), p["trucks"]), {})
        methods.setdefault(name, Method(name, True, {})).by_seed[int(p["seed"])] = r["shifts"]
    order = list(NAMES.values())
    return {key: sorted(m.values(), key=lambda x: (order.index(x.name) if x.name in order else len(order), x.name))
            for key, m in found.items()}


TEST_SET_HEURISTICS = ("auction", "adaptive_routing")
"""the dispatchers the paper's Fig. 8 compares with; the test-set table adds the strongest others"""
TEST_SET_STRONGEST = 3
"""how many of the strongest dispatchers (by mean tons) the test-set table shows beside those"""


def _test_sets(doc: Doc, rows: Rows) -> None:
    shifts = [r for r in _shift_rows(rows, "dispatchers") if r.get("test_set") is not None]
    if not shifts:
        return
    finals = _final_methods(rows)
    doc.h(2, "Tons delivered per test set (the paper's Fig. 8)")
    for mine, mine_rows in _by(shifts, "mine").items():
        fleets = {r["trucks"] for r in mine_rows}
        learned = finals.get((mine, next(iter(fleets)))) if len(fleets) == 1 else None
        learned = [m for m in learned or [] if m.shifts()]
        sets = sorted({r["test_set"] for r in mine_rows})

        def draw(ax: Any, mine_rows: list[dict[str, Any]] = mine_rows, learned: list[Method] = learned,
                 sets: list[int] = sets) -> None:
            for i, (policy, p_rows) in enumerate(sorted(_by(mine_rows, "policy").items())):
                per = _by(p_rows, "test_set")
                stats = [ci(_kpi(per.get(t, []), "tons_delivered")) for t in sets]
                ax.errorbar(sets, [s[0] for s in stats], yerr=[np.nan_to_num(s[1]) for s in stats], marker="o",
                            ms=3, capsize=2, label=policy, color=f"C{i % 10}")
            for j, method in enumerate(learned):
                stats = [_on_set(method, t) for t in sets]
                ax.errorbar(sets, [s[0] for s in stats], yerr=[np.nan_to_num(s[1]) for s in stats], marker="s",
                            ms=4, capsize=2, lw=2, ls=":", label=method.name, color=f"C{(j + 6) % 10}")
            bound = [ci(_kpi(_by(mine_rows, "test_set")[t], "upper_bound_tons"))[0] for t in sets]
            ax.plot(sets, bound, "k--", label="upper bound (LP)")
            ax.set_xlabel("test set")
            ax.set_ylabel("tons per shift")
            ax.set_xticks(sets)
            _legend(ax, fontsize=6, ncol=3)

        seeds = sorted({r["seed"] for r in mine_rows})
        if not learned:
            doc.figure(f"test-sets-{_file_name(mine)}", f"{mine}: tons delivered on each test set, every dispatcher "
                       f"(mean ± 95% CI over {len(seeds)} shift seeds) and the LP upper bound. The learned methods "
                       "are evaluated on the training suite's grid (see above), not here.", _plot(draw, (8.0, 3.8)))
            continue
        train_seeds = max(len(m.by_seed) for m in learned)
        over = (f"over {train_seeds} training seeds' means" if train_seeds > 1 else
                f"over {len(seeds)} shift seeds, one training seed")
        lengths = sorted({int(str(s["policy"]).rpartition("@")[2]) for m in learned for s in m.shifts()
                          if str(s["policy"]).rpartition("@")[2].isdigit()})
        at = f" (at {', '.join(f'{n:,}' for n in lengths)} env steps)" if lengths else ""
        grid = (f"the {len(sets)} test set{'s' if len(sets) != 1 else ''} x {len(seeds)} shift seeds of the "
                f"dispatchers suite at budget `{rows.budget}`")
        doc.figure(f"test-sets-{_file_name(mine)}", f"{mine}: tons delivered on each test set of {grid}: every "
                   f"dispatcher (mean ± 95% CI over the shift seeds), the learned methods' final checkpoints{at} "
                   f"on the same shifts (dotted; mean ± 95% CI {over}) and the LP upper bound.",
                   _plot(draw, (8.0, 3.8)))
        by_policy = _by(mine_rows, "policy")
        ranked = sorted(by_policy, key=lambda p: (-float(np.mean(_kpi(by_policy[p], "tons_delivered"))), p))
        shown = [p for p in TEST_SET_HEURISTICS if p in by_policy]
        shown += [p for p in ranked if p not in shown][:TEST_SET_STRONGEST]
        heur = {p: Method(p, False, {0: by_policy[p]}) for p in shown}
        header = ["test set", *(m.name for m in learned), *(f"`{p}`" for p in shown), "upper bound"]
        table = []
        for t in [*sets, None]:
            cells = [str(t) if t is not None else "all"]
            cells += [pm(*(_on_set(m, t) if t is not None else m.stat("tons_delivered"))) for m in learned]
            cells += [pm(*(_on_set(heur[p], t) if t is not None else heur[p].stat("tons_delivered"))) for p in shown]
            bounds = _kpi([r for r in mine_rows if t is None or r["test_set"] == t], "upper_bound_tons")
            cells.append(f"{float(np.mean(bounds)):,.0f}" if bounds else "-")
            table.append(cells)
        doc.table(header, table, f"{mine}: tons per shift on each test set (the figure's numbers; learned methods "
                  f"{over}; dispatchers over the shift seeds): the learned methods, `auction`, `adaptive_routing` "
                  f"and the {TEST_SET_STRONGEST} strongest other dispatchers; `all` is over every test set.")


def _on_set(method: Method, test_set: int) -> tuple[float, float]:
    """A method's tons on one test set (mean and 95% half-width, as :meth:`Method.stat`)."""
    return Method(method.name, method.learned, {seed: [s for s in shifts if s["test_set"] == test_set]
                                                for seed, shifts in method.by_seed.items()}).stat("tons_delivered")


def _curves(doc: Doc, rows: Rows) -> None:
    train_rows = [r for r in rows.ok.get("training", []) if r["params"]["kind"] == "train"
                  and r["params"]["algo"] in ("qmix", "qmix_gmm")]
    if not train_rows:
        return
    doc.h(2, "Loss and return, QMIX against GMM-QMIX (the paper's Figs. 9-10)")

    def draw(axes: Any) -> None:
        for algo in ("qmix", "qmix_gmm"):
            curves = [r["curves"] for r in train_rows if r["params"]["algo"] == algo]
            for ax, metric in zip(axes, ("loss", "return"), strict=True):
                x, mean, half = _band([{"step": [[s, s] for s, _ in c.get(metric, [])], **c} for c in curves],
                                      "step", metric)
                m, h = np.array(mean, dtype=float), np.nan_to_num(np.array(half, dtype=float))
                ax.plot(x, m, label=NAMES[algo])
                ax.fill_between(x, m - h, m + h, alpha=0.25)
                ax.set_xlabel("training env steps")
                ax.set_ylabel(metric)
        _legend(axes[0], fontsize=7)

    seeds = len({r["params"]["seed"] for r in train_rows})
    doc.figure("loss-return", f"TD loss and training-episode return against env steps, QMIX and GMM-QMIX (mean and "
               f"95% CI band over {seeds} training seed(s), every training cell of the training suite).",
               _plot(draw, (9.0, 3.4), 2))


def _gmm(doc: Doc, rows: Rows) -> None:
    gmm = rows.ok.get("gmm", [])
    if not gmm:
        return
    doc.h(2, "The number of GMM components, K = 3/4/5 (the paper's Fig. 11)")
    per_k: dict[int, list[dict[str, Any]]] = {}
    for r in gmm:
        per_k.setdefault(int(r["params"]["settings"]["gmm_k"]), []).append(r)
    table = []
    stats = []
    for k, k_rows in sorted(per_k.items()):
        seeds = {int(r["params"]["seed"]): r["evaluations"][-1]["shifts"] for r in k_rows}
        m = Method(f"K={k}", True, seeds)
        tons = m.stat("tons_delivered")
        stats.append((k, tons))
        labels = []
        for r in k_rows:
            ph = r.get("phases") or {}
            if ph.get("fitted"):
                labels.append(f"seed {r['params']['seed']}: {', '.join(ph['labels'])} (agreement "
                              f"{100 * ph['agreement']:.0f} % vs chance {100 * ph['chance']:.0f} %)")
            else:
                labels.append(f"seed {r['params']['seed']}: no GMM fit yet")
        table.append([str(k), pm(*tons), "; ".join(labels)])
    length = gmm[0]["params"]["lengths"][-1]
    where = f"{gmm[0]['params']['difficulty']}-{gmm[0]['params']['trucks']}"

    def draw(ax: Any) -> None:
        ax.errorbar([k for k, _ in stats], [s[0] for _, s in stats], yerr=[np.nan_to_num(s[1]) for _, s in stats],
                    marker="o", capsize=3)
        ax.set_xticks([k for k, _ in stats])
        ax.set_xlabel("GMM components K")
        ax.set_ylabel("tons per evaluation shift")

    doc.figure("gmm-k", f"{where}: greedy evaluation tons of GMM-QMIX after {length:,} env steps for each component "
               "count K (mean ± 95% CI over training seeds, or over shifts with one seed).", _plot(draw, (5.0, 3.2)))
    doc.table(["K", "tons", "component phase labels (haul-cycle phase each component is most probable for)"], table,
              f"{where}: the K study, with the phase label of each component (labelled on one shift, agreement "
              "with the simulator's truck states measured on another):")


def _robustness(doc: Doc, rows: Rows) -> None:
    shifts = _shift_rows(rows, "robustness")
    if not shifts:
        return
    doc.h(2, "Robustness: more truck and shovel breakdowns and road closures")
    scales = sorted({r["fault_scale"] for r in shifts})
    table = []
    for mine, mine_rows in _by(shifts, "mine").items():
        for policy, p_rows in sorted(_by(mine_rows, "policy").items()):
            by_scale = _by(p_rows, "fault_scale")
            cells = [f"`{policy}` on {_mine_label(mine)}"]
            for s in scales:
                cells.append(pm(*ci(_kpi(by_scale.get(s, []), "tons_delivered"))))
            for s in scales[1:]:
                cells.append(pm(*_paired(by_scale.get(s, []), by_scale.get(scales[0], [])), "+,.0f"))
            table.append(cells)
    doc.table(["method"] + [f"tons, faults x{s:g}" for s in scales] + [f"Δ tons x{s:g} vs x{scales[0]:g}"
                                                                        for s in scales[1:]], table,
              "Tons per shift as fault rates grow (mean times between truck and shovel breakdowns divided, road "
              "closures per hour multiplied by the scale; a mine without faults gets the moderate preset's), and "
              "the tons lost, paired on the same shifts:")
    capped = sorted({(_mine_label(r["mine"]), r["fault_scale"], note) for r in shifts
                     for note in r.get("fault_capped") or []})
    if capped:
        doc.p("The scale was not reached on these mines: the scaled fault rate is held at the mine limit "
              "(so that column understates the scale):")
        doc.bullets([f"{mine} at x{scale:g}: {note}" for mine, scale, note in capped])


def _fleet(doc: Doc, rows: Rows) -> None:
    shifts = _shift_rows(rows, "fleet")
    if not shifts:
        return
    doc.h(2, "Fleet-size sweep: where the fleet saturates the shovels")
    notes = []
    for mine, mine_rows in _by(shifts, "mine").items():
        def draw(axes: Any, mine_rows: list[dict[str, Any]] = mine_rows) -> None:
            for policy, p_rows in sorted(_by(mine_rows, "policy").items()):
                per = _by(p_rows, "trucks")
                sizes = sorted(per)
                for ax, kpi in zip(axes, ("tons_delivered", "wait_min_per_cycle"), strict=True):
                    stats = [ci(_kpi(per[t], kpi)) for t in sizes]
                    ax.errorbar(sizes, [s[0] for s in stats], yerr=[np.nan_to_num(s[1]) for s in stats], marker="o",
                                capsize=2, label=policy)
            axes[0].set_ylabel("tons per shift")
            axes[1].set_ylabel("waiting, min per cycle")
            for ax in axes:
                ax.set_xlabel("trucks")
            _legend(axes[0], fontsize=6)

        doc.figure(f"fleet-{_file_name(mine)}", f"{_mine_label(mine)}: tons and waiting per cycle against fleet "
                   "size (mean ± 95% CI over shift seeds).", _plot(draw, (9.0, 3.4), 2))
        for policy, p_rows in sorted(_by(mine_rows, "policy").items()):
            per = _by(p_rows, "trucks")
            sizes = sorted(per)
            means = [ci(_kpi(per[t], "tons_delivered"))[0] for t in sizes]
            sat = next((sizes[i] for i in range(len(sizes) - 1)
                        if means[i] > 0 and (means[i + 1] - means[i]) / means[i] < SATURATION_GAIN), None)
            notes.append(f"`{policy}` on {_mine_label(mine)}: " + (
                f"saturates at {sat} trucks (the next size adds under {100 * SATURATION_GAIN:.0f} % tons)"
                if sat is not None else f"does not saturate up to {sizes[-1]} trucks"))
    doc.bullets(notes)


def _fuel(doc: Doc, rows: Rows) -> None:
    shifts = _shift_rows(rows, "dispatchers")
    if not shifts:
        return
    doc.h(2, "Fuel and CO2 per ton")
    table = []
    for mine, mine_rows in _by(shifts, "mine").items():
        for policy, p_rows in sorted(_by(mine_rows, "policy").items()):
            fuel, co2 = _kpi(p_rows, "litres_per_ton"), _kpi(p_rows, "co2_kg_per_ton")
            burn = any(v != 0 for v in fuel + co2)  # 0 everywhere: a mine without a fuel model (OpenMines)
            table.append([f"`{policy}` on {_mine_label(mine)}",
                          pm(*ci(fuel), ".3f") if burn else "n/a (no fuel model)",
                          pm(*ci(co2), ".3f") if burn else "n/a (no fuel model)"])
    doc.table(["method", "fuel, L per t", "CO2, kg per t"], table, "Per dispatcher and mine (dispatchers suite):")


def _replay(doc: Doc, root: Path) -> None:
    for name in REPLAY_NAMES:
        if (root / name).is_file():
            doc.h(2, "Replay")
            doc.p(f"An animated replay of one shift: [{name}]({name}) (`pitfleet simulate --replay`).")
            return


def _failures(doc: Doc, rows: Rows) -> None:
    if not rows.failed:
        return
    doc.h(2, "Failed cells")
    doc.table(["suite", "cell", "attempt", "error"],
              [[r.get("suite", ""), f"`{r.get('cell')}`", str(r.get("attempt")),
                str(r.get("error")).replace("|", "/")] for r in rows.failed],
              f"{len(rows.failed)} cell(s) failed in their latest attempt; `pitfleet reproduce --resume` runs them "
              "again:")


SECTIONS.update({"summary": _summary, "training": _training, "learning": _learning, "utilisation": _utilisation,
                 "scaling": _scaling, "test-sets": _test_sets, "curves": _curves, "gmm": _gmm,
                 "robustness": _robustness, "fleet": _fleet, "fuel": _fuel})


__all__ = ["REPORT_HTML", "REPORT_MD", "SECTIONS", "build", "check_report_paths", "load", "pm", "read_rows",
           "section_markdown", "write_report"]
