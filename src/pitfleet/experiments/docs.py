"""``pitfleet report --docs``: the generated blocks of the results pages, rebuilt from their committed rows.

A results page (``docs/results/*.md``) is hand-written prose around *generated blocks*; the prose says what was
run and what it means, the blocks hold every measured number, produced from the rows the page keeps under
``docs/results/data/``::

    <!-- generated: paired source=data/screen.jsonl baseline=sptf date=2026-12-15 -->
    (the tool writes this part: a line naming the rows, their revisions and date, then the table)
    <!-- end generated -->

Each marker is a line of its own; the start marker names the block's kind and its attributes (``key=value`` or
``key="value with spaces"``). The kinds:

- ``study``: the tables of ``scripts/learning_study.py report`` for a study folder (``source=data/DIR``).
- ``ablation``: one row per recipe of several study folders (``source=data/A,data/B``, each labelled by
  ``labels="what A changes,what B changes"``) in one cell (``cell=difficult-16``): its seeds and the
  difference of ``best.pt`` and ``last.pt`` to the cell's best heuristic (t-interval over training seeds, in
  percent), as the ``study`` block computes it.
- ``paired``: tons per policy and the paired difference to ``baseline`` on common random numbers, from
  ``pitfleet evaluate --json`` rows (``source`` may name several files, comma-separated; ``policies`` keeps the
  policies that match one of its comma-separated ``fnmatch`` patterns, in the pattern order).
- ``runs``: steps, wall time and greedy evaluations of training run folders (``metrics.csv``); ``levels`` names
  ``pitfleet evaluate`` rows of the evaluations' grid, whose policies' mean tons follow the table.
- ``service``: the figures of ``benchmarks/service_load.py`` rows against the service's targets.
- ``dispatchers``: the dispatcher comparison of one mine (``mine=``): per dispatcher tons, cycles, waiting, truck
  and shovel utilisation, match factor, fuel, CO2 and task completion with their 95% CIs and the paired
  difference to each of ``baselines`` (default ``greedy,random``) (``table=summary``, the default), or the mean
  tons per test set with the LP upper bound (``table=test-sets``); from the rows of ``pitfleet reproduce``'s
  ``dispatchers`` suite (each cell's latest attempt; failed cells are counted, not shown) or of ``pitfleet
  evaluate --json``.
- ``report``: one section of ``pitfleet reproduce``'s report (the same code writes both), without its heading,
  for a reproduction folder committed under the results folder (``source=data/DIR``, holding the
  ``<suite>.jsonl`` rows): ``section=summary`` (the default; ``claims=yes`` adds the statements on the paper's
  claims that follow its table) or any other of :data:`pitfleet.experiments.report.SECTIONS`. A figure of the
  section is a link to the folder's ``figures/`` PNG, which must be committed (``pitfleet report DIR`` writes it).
- ``table``: chosen fields of any JSON-lines rows (e.g. a ``benchmarks/*.py`` script's output) as a markdown
  table, a row per kept row in file order: ``fields=a,b,c`` (the columns, in order; at most
  :data:`MAX_TABLE_FIELDS`), ``labels="A,B,C"`` (their headings; default the field names), ``where="key=value,..."``
  (keep the rows whose fields all equal these values: a string as written, a number by value, a bool as
  true/false; a row lacking the key is left out), ``format="field=SPEC,..."`` (a Python number format per field,
  e.g. ``wall_s=.1f`` or ``trucks=,d``). Without a format an integer is written with thousands separators and a
  float with :data:`FLOAT_FORMAT` (two decimals); null is ``-``; a list of such values is its items, each written
  so, separated by spaces (an empty list is ``-``). A kept row lacking a shown field is an error unless
  ``missing="TEXT"`` says what such a cell shows (at most :data:`MAX_MISSING_CHARS` characters, e.g. ``-``), and
  so are more than :data:`MAX_TABLE_ROWS` kept rows.

Every block states the revisions found in its rows and a date: the rows' ``date`` fields, or else the marker's
``date=YYYY-MM-DD`` (the day the rows were made; rows of ``pitfleet evaluate`` carry no date). Paths are relative
to the results folder and must stay inside it. :func:`update_docs` rewrites the stale blocks in place (each page
atomically); with ``check`` it rewrites nothing and returns the stale blocks.

One page outside the results folder is handled too: when the results folder is ``REPO/docs/results``, the
repository's ``README.md`` (``REPO/README.md``) is a page as well if it holds a start marker. Its blocks' sources
are resolved relative to the results folder like every other page's (``source=data/...``) and must stay inside
it; the links a block writes are relative to the page that holds it (``docs/results/data/...`` in the README).
No other file outside the folder is read or written.
"""

from __future__ import annotations

import fnmatch
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pitfleet.errors import PitfleetError

if TYPE_CHECKING:
    from pitfleet.experiments.learning import StudyReport

DEFAULT_DOCS = "docs/results"
MAX_PAGE_BYTES = 2_000_000
"""a results page larger than this is refused (they are a few tens of kB)"""
MAX_ROWS_BYTES = 64_000_000
"""a rows file larger than this is refused"""
MAX_SOURCES = 16
"""files one block may name"""
MAX_BLOCKS = 200
"""generated blocks one page may hold"""
README = "README.md"
"""the repository's page that is handled with the results folder ``REPO/docs/results`` (see the module doc)"""

_START = re.compile(r"<!--\s*generated:\s*(?P<spec>.*?)\s*-->")
_END = re.compile(r"<!--\s*end generated\s*-->")
_ATTR = re.compile(r'(?P<key>[a-z_]+)=(?:"(?P<quoted>[^"]*)"|(?P<plain>[^\s"]+))')
_DATE = re.compile(r"\d{4}-\d{2}-\d{2}")


@dataclass
class Block:
    """One generated block of a page."""

    page: Path
    line: int
    """1-based line of the start marker"""
    kind: str
    attrs: dict[str, str]
    indent: str
    """the start marker's leading whitespace, given to every non-empty line of the body (a block in a list item)"""
    start: int
    """index of the first body line"""
    end: int
    """index of the end marker's line"""

    def where(self) -> str:
        return f"{self.page.name} line {self.line} ({self.kind} block)"


@dataclass
class Stale:
    """A block whose text differs from what its rows give."""

    page: Path
    line: int
    kind: str
    source: str

    def __str__(self) -> str:
        return f"{self.page.name} line {self.line}: the {self.kind} block of {self.source} is out of date"


@dataclass
class DocsOutcome:
    """What :func:`update_docs` did."""

    pages: int
    blocks: int
    stale: list[Stale]
    rewritten: list[Path]


def parse_blocks(page: Path, lines: Sequence[str]) -> list[Block]:
    """The generated blocks of a page's lines (without their newlines).

    Raises:
        PitfleetError: a marker without its pair, a nested start marker, a bad attribute, an unknown kind.
    """
    blocks: list[Block] = []
    open_at: tuple[int, str, str, dict[str, str]] | None = None
    fenced = False
    for index, text in enumerate(lines):
        stripped = text.strip()
        if stripped.startswith(("```", "~~~")) and open_at is None:
            fenced = not fenced  # a marker shown in a code example is not a block
        if fenced:
            continue
        start, end = _START.fullmatch(stripped), _END.fullmatch(stripped)
        if start:
            if open_at is not None:
                raise PitfleetError(f"{page.name} line {index + 1}: a generated block starts inside the block of line "
                                    f"{open_at[0] + 1}; add `<!-- end generated -->` before it")
            kind, attrs = _spec(page, index + 1, start["spec"])
            open_at = (index, text[:len(text) - len(text.lstrip())], kind, attrs)
        elif end:
            if open_at is None:
                raise PitfleetError(f"{page.name} line {index + 1}: `<!-- end generated -->` without a start marker "
                                    "above it; remove it or add `<!-- generated: KIND source=... -->`")
            first, indent, kind, attrs = open_at
            blocks.append(Block(page, first + 1, kind, attrs, indent, first + 1, index))
            open_at = None
            if len(blocks) > MAX_BLOCKS:
                raise PitfleetError(f"{page.name}: more than {MAX_BLOCKS} generated blocks; split the page")
        elif "generated:" in stripped and stripped.startswith("<!--"):
            raise PitfleetError(f"{page.name} line {index + 1}: a generated marker must be the whole line and end "
                                "with `-->`; write `<!-- generated: KIND source=... -->`")
    if open_at is not None:
        raise PitfleetError(f"{page.name} line {open_at[0] + 1}: the generated block has no "
                            "`<!-- end generated -->`; add it after the block")
    return blocks


def _spec(page: Path, line: int, spec: str) -> tuple[str, dict[str, str]]:
    kind, _, rest = spec.partition(" ")
    if kind not in KINDS:
        raise PitfleetError(f"{page.name} line {line}: unknown block kind {kind!r}; use one of "
                            f"{', '.join(sorted(KINDS))}")
    attrs: dict[str, str] = {}
    position = 0
    rest = rest.strip()
    for match in _ATTR.finditer(rest):
        gap = rest[position:match.start()]
        if gap.strip():
            break
        key = match["key"]
        if key in attrs:
            raise PitfleetError(f"{page.name} line {line}: attribute {key} is given twice; keep one")
        attrs[key] = match["quoted"] if match["quoted"] is not None else match["plain"]
        position = match.end()
    if rest[position:].strip():
        raise PitfleetError(f"{page.name} line {line}: cannot read the attributes at {rest[position:][:40]!r}; write "
                            'key=value or key="value with spaces"')
    allowed = KINDS[kind].attrs
    unknown = sorted(set(attrs) - allowed - {"source", "date"})
    if unknown:
        raise PitfleetError(f"{page.name} line {line}: the {kind} block has no attribute {unknown[0]}; use "
                            f"{', '.join(sorted(allowed | {'source', 'date'}))}")
    if "source" not in attrs:
        raise PitfleetError(f"{page.name} line {line}: the {kind} block needs source=data/FILE, the rows it is made "
                            "from")
    if "date" in attrs and not _DATE.fullmatch(attrs["date"]):
        raise PitfleetError(f"{page.name} line {line}: date={attrs['date']!r} is not a date; write date=YYYY-MM-DD")
    return kind, attrs


# -- generating ------------------------------------------------------------------------------------------------


@dataclass
class _Source:
    """What a block's generator gets: its attributes and its files, resolved inside the results folder."""

    block: Block
    root: Path
    paths: list[Path]

    def attr(self, name: str, default: str | None = None) -> str:
        value = self.block.attrs.get(name, default)
        if value is None:
            raise PitfleetError(f"the {self.block.kind} block needs {name}=...")
        return value

    def rows(self, path: Path) -> list[dict[str, Any]]:
        from pitfleet.experiments.rows import read_jsonl

        if path.is_file() and path.stat().st_size > MAX_ROWS_BYTES:
            raise PitfleetError(f"{self.name(path)} is larger than {MAX_ROWS_BYTES:,} bytes; split it")
        return read_jsonl(path, "rows", fix="fix or remove that line", complete=True, label=self.name(path))

    def name(self, path: Path) -> str:
        return path.relative_to(self.root).as_posix()

    def link(self, path: Path) -> str:
        """A path as the page holding the block links it: relative to the page's folder."""
        return Path(os.path.relpath(path, self.block.page.parent)).as_posix()

    def header(self, revisions: Sequence[Any], dates: Sequence[Any] = (), extra: Sequence[Path] = ()) -> str:
        """The line that opens every block: its rows (linked), their revisions and date."""
        revs = sorted({str(r) for r in revisions if r not in (None, "")})
        found = sorted({str(d)[:10] for d in dates if d})
        if not found and "date" in self.block.attrs:
            found = [self.block.attrs["date"]]
        if not found:
            raise PitfleetError(f"the rows of {', '.join(self.name(p) for p in self.paths)} carry no date; add "
                                "date=YYYY-MM-DD (the day they were made) to the block's marker")
        links = ", ".join(f"[{self.link(p)}]({self.link(p)}{'/' if p.is_dir() else ''})"
                          for p in [*self.paths, *extra])
        plural = "s" if len(revs) > 1 else ""
        rev = f"revision{plural} {', '.join(revs)}" if revs else "revision not recorded"
        return f"_Generated by `pitfleet report --docs` from {links}: {rev}; {', '.join(found)}._"


@dataclass(frozen=True)
class _Kind:
    make: Callable[[_Source], list[str]]
    attrs: frozenset[str]


def _resolve(block: Block, root: Path, attr: str = "source") -> list[Path]:
    names = [n.strip() for n in block.attrs[attr].split(",")]
    if not all(names):
        raise PitfleetError(f"{attr}={block.attrs[attr]!r} has an empty item; separate paths by single commas")
    if len(names) > MAX_SOURCES:
        raise PitfleetError(f"{attr} names {len(names)} files; at most {MAX_SOURCES}")
    paths = []
    for name in names:
        if Path(name).is_absolute():
            raise PitfleetError(f"{attr} {name!r} is an absolute path; give it relative to the results folder, "
                                "e.g. data/FILE")
        path = (root / name).resolve()
        if not path.is_relative_to(root):
            raise PitfleetError(f"{attr} {name!r} is outside the results folder; keep the rows under it (data/)")
        if not path.exists():
            raise PitfleetError(f"{attr} {name} does not exist; commit the rows or fix the path")
        paths.append(path)
    return paths


def generate(block: Block, root: Path) -> list[str]:
    """The body of a block (its lines, indented like its marker), from its rows.

    Raises:
        PitfleetError: missing or malformed rows, a bad attribute (one line naming the page, line and the fix).
    """
    try:
        source = _Source(block, root, _resolve(block, root))
        lines = KINDS[block.kind].make(source)
    except PitfleetError as err:
        raise PitfleetError(f"{block.where()}: {err}") from None
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:  # a field of the wrong shape
        raise PitfleetError(f"{block.where()}: its rows are not what a {block.kind} block reads ({type(err).__name__}: "
                            f"{err}); check the files of source={block.attrs['source']}") from None
    return [block.indent + line if line else "" for line in lines]


# -- study -----------------------------------------------------------------------------------------------------


def _study_report(src: _Source, path: Path) -> StudyReport:
    """:func:`~pitfleet.experiments.learning.study_report` of a source folder, its errors naming the folder inside
    the results (not the absolute path, nor the ``DIR`` of the study script)."""
    from pitfleet.experiments.learning import study_report

    try:
        return study_report(path)
    except PitfleetError as err:
        text = str(err).replace(str(path), src.name(path)).removeprefix("DIR: ").removeprefix("report: ")
        raise PitfleetError(text) from None


def _study(src: _Source) -> list[str]:
    from pitfleet.experiments.learning import STUDY_FILE

    if len(src.paths) != 1 or not src.paths[0].is_dir():
        raise PitfleetError("source must be one study folder (written by learning_study.py run)")
    if not (src.paths[0] / STUDY_FILE).is_file():  # named inside the results, as the ablation block does
        raise PitfleetError(f"{src.name(src.paths[0])} is not a study folder (it has no {STUDY_FILE}); give a "
                            "folder written by learning_study.py run")
    report = _study_report(src, src.paths[0])
    revisions = [r for cell in report.cells for r in cell.revisions]
    return [src.header(revisions), "", *report.to_markdown().rstrip("\n").splitlines()]


def _ablation(src: _Source) -> list[str]:
    from pitfleet.experiments.learning import STUDY_FILE

    labels = [x.strip() for x in src.attr("labels").split(",")]
    if not all(labels):
        raise PitfleetError(f"labels={src.attr('labels')!r} has an empty item; give one label per folder of source, "
                            "comma-separated, in the same order")
    if len(labels) != len(src.paths):
        raise PitfleetError(f"labels names {len(labels)} variants for {len(src.paths)} study folders; give one "
                            "label per folder of source, comma-separated, in the same order")
    wanted = src.attr("cell")
    revisions: list[str] = []
    out = ["", "| variant | study | recipe, seeds | `best.pt` vs the best heuristic "
           "| `last.pt` vs the best heuristic |", "|---|---|---|---:|---:|"]
    for label, path in zip(labels, src.paths, strict=True):
        if not path.is_dir():
            raise PitfleetError(f"{src.name(path)} is not a study folder (written by learning_study.py run)")
        if not (path / STUDY_FILE).is_file():
            raise PitfleetError(f"{src.name(path)} is not a study folder (it has no {STUDY_FILE}); give folders "
                                "written by learning_study.py run")
        cells = {c.cell: c for c in _study_report(src, path).cells}
        if wanted not in cells:
            raise PitfleetError(f"{src.name(path)} has no finished cell {wanted}; it has "
                                f"{', '.join(cells) or 'none'}")
        cell = cells[wanted]
        revisions += cell.revisions
        by_recipe: dict[str, dict[str, Any]] = {}
        for row in cell.learners:
            by_recipe.setdefault(row.recipe, {})[row.checkpoint] = row
        for recipe, rows in by_recipe.items():
            seeds = next(iter(rows.values())).seeds
            span = ", ".join(str(x) for x in seeds)
            diffs = [_pct(rows[k]) if k in rows else "-" for k in ("best", "last")]
            shown = label.replace("|", "\\|")  # a bar of the label would end its cell
            out.append(f"| {shown} | [{path.name}]({src.link(path)}/) | {recipe}, seed{'s' if len(seeds) > 1 else ''} "
                       f"{span} | {diffs[0]} vs `{cell.best_heuristic}` | {diffs[1]} |")
    return [src.header(revisions), *out]


def _pct(row: Any) -> str:
    half = f" ± {row.diff_ci_pct:.2f}" if math.isfinite(row.diff_ci_pct) else ""
    return f"{row.diff_pct:+.2f}{half}%"


# -- paired ----------------------------------------------------------------------------------------------------

_EVAL_FIELDS = ("policy", "mine", "test_set", "seed", "hours", "trucks", "tons_delivered")


def short_policy(name: str) -> str:
    """A policy's name in a table: a checkpoint ``.../RUN/checkpoints/FILE`` as ``RUN/FILE``."""
    parts = name.split("/")
    if len(parts) >= 3 and parts[-2] == "checkpoints":
        return f"{parts[-3]}/{parts[-1]}"
    return name


def _check_eval_row(src: _Source, path: Path, number: int, row: Mapping[str, Any]) -> None:
    missing = [f for f in _EVAL_FIELDS if f not in row]
    tons = row.get("tons_delivered")
    if missing or not isinstance(tons, (int, float)) or not math.isfinite(tons):
        why = f"no {missing[0]}" if missing else "tons_delivered is not a number"
        raise PitfleetError(f"row {number} of {src.name(path)} is not a row of pitfleet evaluate ({why}); "
                            "fix or remove it")


def _eval_rows(src: _Source, paths: Sequence[Path] | None = None) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for path in src.paths if paths is None else paths:
        if path.is_dir():
            raise PitfleetError(f"source {src.name(path)} is a folder; give the rows file (pitfleet evaluate --json)")
        for number, row in enumerate(src.rows(path), 1):
            _check_eval_row(src, path, number, row)
            rows.append(row)
    for name in ("hours", "trucks"):
        values = {row[name] for row in rows}
        if len(values) > 1:
            raise PitfleetError(f"the rows mix {name} {sorted(values, key=str)}; a paired table compares shifts of "
                                "one setting: give files of one setting")
    _no_shift_twice(rows)
    return rows


def _no_shift_twice(rows: Sequence[Mapping[str, Any]]) -> None:
    """Refuse rows that hold one (policy, mine, test set, seed) twice."""
    keys = set()
    for row in rows:
        key = (row["policy"], row["mine"], row["test_set"], row["seed"])
        if key in keys:
            raise PitfleetError(f"the rows hold shift {key} twice; remove one")
        keys.add(key)


def _paired(src: _Source) -> list[str]:
    from pitfleet.experiments.evaluate import paired_difference
    from pitfleet.experiments.stats import mean_ci

    rows = _eval_rows(src)
    baseline = src.attr("baseline")
    names = list(dict.fromkeys(row["policy"] for row in rows))
    if baseline not in names:
        raise PitfleetError(f"baseline={baseline!r} has no rows in the source; name a policy of its rows "
                            f"({', '.join(names[:6])})")
    patterns = [p.strip() for p in src.block.attrs.get("policies", "").split(",") if p.strip()]
    if patterns:
        shown = []
        for pattern in patterns:
            matched = [n for n in names if fnmatch.fnmatchcase(n, pattern) and n not in shown]
            if not matched:
                raise PitfleetError(f"policies: {pattern!r} matches no policy of the rows; fix the pattern")
            shown += matched
    else:
        shown = [baseline] + [n for n in names if n != baseline]
    base_tons = {(r["mine"], r["test_set"], r["seed"]): float(r["tons_delivered"]) for r in rows
                 if r["policy"] == baseline}
    label = f"`{short_policy(baseline)}`"
    out = [src.header([r.get("revision") for r in rows if r["policy"] in shown],
                      [r.get("date") for r in rows if r["policy"] in shown]), "",
           f"| policy | shifts | tons (95% CI) | Δ vs {label}, paired (95% CI) | Δ % |",
           "|---|---:|---:|---:|---:|"]
    for name in shown:
        mine = [r for r in rows if r["policy"] == name]
        tons, half = mean_ci([float(r["tons_delivered"]) for r in mine])
        cells = ["", ""]
        if name != baseline:
            keys = [(r["mine"], r["test_set"], r["seed"]) for r in mine]
            lacking = [k for k in keys if k not in base_tons]
            if lacking:
                raise PitfleetError(f"{short_policy(name)} has {len(lacking)} shifts the baseline {baseline} lacks "
                                    f"(e.g. {lacking[0]}); add the baseline's rows of those shifts to source")
            diff, diff_half, _ = paired_difference(rows, name, baseline)
            base_mean = sum(base_tons[k] for k in keys) / len(keys)
            cells = [_pm(diff, diff_half, ",.0f", sign=True), _pm(100 * diff / base_mean, 100 * diff_half / base_mean,
                                                                  ".2f", sign=True) + "%"]
        out.append(f"| `{short_policy(name)}` | {len(mine)} | {_pm(tons, half, ',.0f')} | {cells[0]} | {cells[1]} |")
    return out


def _pm(value: float, half: float, fmt: str, sign: bool = False) -> str:
    text = format(value, ("+" if sign else "") + fmt)
    return text if not math.isfinite(half) else f"{text} ± {format(half, fmt)}"


# -- runs ------------------------------------------------------------------------------------------------------


def _runs(src: _Source) -> list[str]:
    from pitfleet.learn.plot import read_metrics

    if len(src.paths) != 1 or not src.paths[0].is_dir():
        raise PitfleetError("source must be one folder of run folders (each with the metrics.csv of pitfleet train)")
    runs = sorted(p for p in src.paths[0].iterdir() if (p / "metrics.csv").is_file())
    if not runs:
        raise PitfleetError(f"{src.name(src.paths[0])} holds no run folder with a metrics.csv")
    levels: list[Path] = _resolve(src.block, src.root, "levels") if "levels" in src.block.attrs else []
    level_rows = _eval_rows(src, levels) if levels else []
    out = [src.header([r.get("revision") for r in level_rows], [r.get("date") for r in level_rows], levels), "",
           "| run | env steps | wall min | greedy evaluations: tons (at env steps) |", "|---|---:|---:|---|"]
    for run in runs:
        try:
            metrics = read_metrics(run)
        except PitfleetError as err:
            raise PitfleetError(str(err).removeprefix("plot: ")) from None
        wall = dict(metrics.get("wall_s", []))
        if not wall:
            raise PitfleetError(f"{src.name(run)}/metrics.csv has no wall_s column; give a run of pitfleet train")
        last = max(wall)
        evals = ", ".join(f"{tons:,.0f} ({step / 1000:.0f}k)" for step, tons in metrics.get("eval_tons", [])) or "none"
        out.append(f"| {run.name} | {int(last):,} | {wall[last] / 60:.1f} | {evals} |")
    if level_rows:
        from pitfleet.experiments.evaluate import summarise

        means = sorted(summarise(level_rows, ("policy",)), key=lambda m: -float(m["tons_delivered"]))
        grid = {(r["mine"], r["test_set"], r["seed"]) for r in level_rows}
        out += ["", f"Mean tons of the dispatchers on the same grid ({len(grid)} shifts): "
                + ", ".join(f"`{short_policy(m['policy'])}` {m['tons_delivered']:,.0f}" for m in means) + "."]
    return out


# -- service ---------------------------------------------------------------------------------------------------

STEADY_P99_MS = 50.0
PEAK_PER_S = 200.0
EVENTS_PER_S = 1000.0
SHED_MS = 10.0
ADMITTED_P99_MS = 250.0
RECOVERY_S = 5.0
RATE_SHARE = 0.95
"""the service's load targets (see docs/guide/serve.md); the steady phase meets its rate at this share of it"""


def _met(ok: bool, target: str) -> str:
    return f"{target}: met" if ok else f"{target}: **not met**"


def _service(src: _Source) -> list[str]:
    if len(src.paths) != 1 or src.paths[0].is_dir():
        raise PitfleetError("source must be one rows file of benchmarks/service_load.py")
    path = src.paths[0]
    phases: dict[str, Mapping[str, Any]] = {}
    for number, row in enumerate(src.rows(path), 1):
        phase = row.get("phase")
        if phase not in ("steady", "peak", "overload"):
            raise PitfleetError(f"row {number} of {src.name(path)} has no phase steady, peak or overload; fix or "
                                "remove it")
        if phase in phases:
            raise PitfleetError(f"{src.name(path)} holds phase {phase} twice; keep one run's rows")
        phases[phase] = row

    def num(row: Mapping[str, Any], field: str) -> float:
        value = row.get(field)
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise PitfleetError(f"the {row['phase']} row of {src.name(path)} has no number {field}; fix the row")
        return float(value)

    out = [src.header([r.get("revision") for r in phases.values()], [r.get("date") for r in phases.values()]), "",
           "| phase | figure | value | target |", "|---|---|---:|---|"]
    if "steady" in phases:
        s = phases["steady"]
        rate, per_s = num(s, "rate"), num(s, "per_s")
        out += [f"| steady ({rate:g} pairs/s offered, {num(s, 'seconds'):g} s) | pairs/s achieved | {per_s:.1f} | "
                f"{_met(per_s >= RATE_SHARE * rate, f'{rate:g}')} |",
                f"| | assignment p50 / p95 / p99, end to end | {num(s, 'p50_ms'):.1f} / {num(s, 'p95_ms'):.1f} / "
                f"{num(s, 'p99_ms'):.1f} ms | "
                f"{_met(num(s, 'p99_ms') <= STEADY_P99_MS, f'p99 ≤ {STEADY_P99_MS:g} ms')} |",
                f"| | assignment p50 / p99 inside the service | {num(s, 'service_p50_ms'):.1f} / "
                f"{num(s, 'service_p99_ms'):.1f} ms | |",
                f"| | event p50 / p99, end to end | {num(s, 'event_p50_ms'):.1f} / {num(s, 'event_p99_ms'):.1f} ms | |",
                f"| | service CPU per pair | {num(s, 'service_cpu_ms_per_pair'):.1f} ms | |",
                f"| | errors | {num(s, 'errors'):,.0f} | {_met(num(s, 'errors') == 0, '0')} |"]
    if "peak" in phases:
        p = phases["peak"]
        out += [f"| peak (closed loop, {num(p, 'seconds'):.0f} s) | stateful assignments/s | {num(p, 'per_s'):.1f} "
                f"(p99 {num(p, 'p99_ms'):.1f} ms) | {_met(num(p, 'per_s') >= PEAK_PER_S, f'≥ {PEAK_PER_S:g}')} |",
                f"| | service CPU share (CPU s per s) | {num(p, 'service_cpu_share'):.2f} | |",
                f"| events (batches of {num(p, 'event_batch'):.0f}, closed loop) | events/s | "
                f"{num(p, 'events_per_s'):,.0f} | "
                f"{_met(num(p, 'events_per_s') >= EVENTS_PER_S, f'≥ {EVENTS_PER_S:,.0f}')} |"]
    if "overload" in phases:
        o = phases["overload"]
        shed, shed_p99 = num(o, "shed"), o.get("shed_p99_ms")
        shed_ok = shed > 0 and isinstance(shed_p99, (int, float)) and shed_p99 <= SHED_MS
        admitted_s, recovery = num(o, "admitted_p99_ms") / 1000, num(o, "recovery_s")
        out += [f"| overload ({num(o, 'offered_per_s'):,.0f} offered/s, {num(o, 'seconds'):g} s) | offered / admitted "
                f"/ shed / other errors | {num(o, 'offered'):,.0f} / {num(o, 'admitted'):,.0f} / {shed:,.0f} / "
                f"{num(o, 'other_errors'):,.0f} | {_met(shed_ok, f'excess shed with 429/503 within {SHED_MS:g} ms')} |",
                f"| | admitted p99; recovery | {admitted_s:.2f} s; {recovery:.2f} s | "
                f"{_met(admitted_s * 1000 <= ADMITTED_P99_MS, f'≤ {ADMITTED_P99_MS:g} ms')}; "
                f"{_met(recovery <= RECOVERY_S, f'≤ {RECOVERY_S:g} s')} |"]
    return out


# -- dispatchers -----------------------------------------------------------------------------------------------

DISPATCHER_TABLES = ("summary", "test-sets")
_DISPATCHER_COLUMNS = (("tons_delivered", 1.0, ",.0f"), ("cycles", 1.0, ".1f"), ("wait_min_per_cycle", 1.0, ".2f"),
                       ("truck_utilisation", 100.0, ".1f"), ("shovel_utilisation", 100.0, ".1f"),
                       ("match_factor_observed", 1.0, ".2f"), ("litres_per_ton", 1.0, ".3f"),
                       ("co2_kg_per_ton", 1.0, ".3f"), ("pct_of_upper_bound", 1.0, ".1f"))


def _shift_rows(src: _Source) -> tuple[list[dict[str, Any]], int]:
    """The shifts of the source files, and the failed cells left out.

    A row of ``pitfleet reproduce`` (it has ``suite``) gives its ``kpis``, of the latest attempt of its cell, when
    that attempt is ``ok``; a row of ``pitfleet evaluate --json`` is a shift itself.
    """
    shifts: list[dict[str, Any]] = []
    failed = 0
    for path in src.paths:
        if path.is_dir():
            raise PitfleetError(f"source {src.name(path)} is a folder; give the rows file (DIR/dispatchers.jsonl of "
                                "pitfleet reproduce, or pitfleet evaluate --json)")
        latest: dict[str, tuple[int, dict[str, Any]]] = {}
        for number, row in enumerate(src.rows(path), 1):
            if "suite" not in row:
                _check_eval_row(src, path, number, row)
                shifts.append(row)
                continue
            if row["suite"] != "dispatchers":
                raise PitfleetError(f"row {number} of {src.name(path)} is a row of the {row['suite']} suite; a "
                                    "dispatchers block reads the dispatchers suite's rows (DIR/dispatchers.jsonl)")
            cell = str(row["cell"])
            if cell not in latest or int(row["attempt"]) >= int(latest[cell][1]["attempt"]):
                latest[cell] = (number, row)
        for number, row in latest.values():
            if row.get("status") != "ok":
                failed += 1
                continue
            _check_eval_row(src, path, number, row["kpis"])
            shifts.append({"revision": row.get("revision"), **row["kpis"]})
    _no_shift_twice(shifts)
    return shifts, failed


def _dispatchers(src: _Source) -> list[str]:
    from pitfleet.experiments.evaluate import paired_difference, summarise
    from pitfleet.experiments.stats import mean_ci

    table = src.attr("table", "summary")
    if table not in DISPATCHER_TABLES:
        raise PitfleetError(f"table={table!r} is not a table of a dispatchers block; use one of "
                            f"{', '.join(DISPATCHER_TABLES)}")
    shifts, failed = _shift_rows(src)
    if not shifts:
        raise PitfleetError("the rows hold no finished shift")
    mines = list(dict.fromkeys(str(r["mine"]) for r in shifts))
    if "mine" in src.block.attrs:
        mine = src.block.attrs["mine"]
        if mine not in mines:
            raise PitfleetError(f"mine={mine!r} has no rows in the source; name one of {', '.join(mines[:6])}")
    elif len(mines) == 1:
        mine = mines[0]
    else:
        raise PitfleetError(f"the rows hold {len(mines)} mines; add mine=NAME (one of {', '.join(mines[:6])})")
    rows = [r for r in shifts if str(r["mine"]) == mine]
    for name in ("hours", "trucks"):
        settings = {r[name] for r in rows}
        if len(settings) > 1:
            raise PitfleetError(f"the rows of {mine} mix {name} {sorted(settings, key=str)}; a dispatchers table "
                                "compares shifts of one setting: give files of one setting")
    summaries = sorted(summarise(rows, ("policy",)), key=lambda m: (-float(m["tons_delivered"]), str(m["policy"])))
    order = [str(m["policy"]) for m in summaries]
    sets, seeds = sorted({r["test_set"] for r in rows}), sorted({r["seed"] for r in rows})
    left_out = f"; {failed} failed cell{'s' if failed != 1 else ''} left out" if failed else ""
    setting = f"{rows[0]['hours']:g} h, {rows[0]['trucks']} trucks{left_out}."
    seeds_text = f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''}"
    if table == "test-sets":
        lead = f"{mine}: mean tons delivered per test set over {seeds_text}, {setting}"
    else:
        lead = f"{mine}: {len(sets)} test set{'s' if len(sets) != 1 else ''} x {seeds_text}, {setting}"
    out = [src.header([r.get("revision") for r in rows], [r.get("date") for r in rows]), "", lead, ""]
    if table == "test-sets":
        out += ["| test set | " + " | ".join(f"`{short_policy(p)}`" for p in order) + " | upper bound |",
                "|---:|" + "---:|" * (len(order) + 1)]
        for test_set in sets:
            here = [r for r in rows if r["test_set"] == test_set]
            cells = [str(test_set)]
            for policy in order:
                tons = [float(r["tons_delivered"]) for r in here if r["policy"] == policy]
                cells.append(f"{sum(tons) / len(tons):,.0f}" if tons else "-")
            bounds = [float(r["upper_bound_tons"]) for r in here if r.get("upper_bound_tons") is not None]
            cells.append(f"{sum(bounds) / len(bounds):,.0f}" if bounds else "-")
            out.append("| " + " | ".join(cells) + " |")
        return out
    baselines = [b.strip() for b in src.attr("baselines", "greedy,random").split(",") if b.strip()]
    for base in baselines:
        if base not in order:
            raise PitfleetError(f"baselines: {base!r} has no rows of {mine}; name policies of its rows "
                                f"({', '.join(order[:6])})")
    out += ["| dispatcher | shifts | tons delivered | cycles | wait min/cycle | truck util % | shovel util % | match "
            "factor | L/t | kg CO2/t | task completion % | " + " | ".join(f"Δ tons vs `{b}`" for b in baselines) + " |",
            "|---|" + "---:|" * (10 + len(baselines))]
    for summary in summaries:
        policy = str(summary["policy"])
        mine_rows = [r for r in rows if r["policy"] == policy]
        cells = [f"`{short_policy(policy)}`", str(len(mine_rows))]
        for kpi, scale, fmt in _DISPATCHER_COLUMNS:
            values = [float(r[kpi]) for r in mine_rows if isinstance(r.get(kpi), (int, float))]
            if not values:
                cells.append("-")
                continue
            mean, half = mean_ci(values)
            cells.append(_pm(scale * mean, scale * half, fmt))
        for base in baselines:
            if base == policy:
                cells.append("-")
                continue
            diff, half, pairs = paired_difference(rows, policy, base)
            if not pairs:
                cells.append("no common shifts")
                continue
            mark = " **beats**" if diff - half > 0 else (" worse" if diff + half < 0 else "")
            cells.append(_pm(diff, half, ",.0f", sign=True) + mark)
        out.append("| " + " | ".join(cells) + " |")
    return out


# -- table -----------------------------------------------------------------------------------------------------

MAX_TABLE_FIELDS = 24
"""columns one table block may show"""
MAX_TABLE_ROWS = 500
"""rows one table block may show (narrow them with ``where``)"""
FLOAT_FORMAT = ",.2f"
"""a float's default format in a table block (an integer's is ``,d``)"""
MAX_MISSING_CHARS = 40
"""the longest ``missing=`` text of a table block"""
_FIELD = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*")
_PAIR_SPLIT = re.compile(r",(?=\s*[A-Za-z_][A-Za-z0-9_.-]*\s*=)")


def _names(src: _Source, attr: str) -> list[str]:
    names = [n.strip() for n in src.block.attrs[attr].split(",")]
    if not all(names):
        raise PitfleetError(f"{attr}={src.block.attrs[attr]!r} has an empty item; separate them by single commas")
    return names


def _pairs(src: _Source, attr: str) -> dict[str, str]:
    """``key=value,key2=value2`` of an attribute (a comma not followed by ``key=`` belongs to the value, so
    ``format="tons=,.0f"`` reads)."""
    pairs: dict[str, str] = {}
    if attr not in src.block.attrs:
        return pairs
    for item in _PAIR_SPLIT.split(src.block.attrs[attr]):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not _FIELD.fullmatch(key) or not value:
            raise PitfleetError(f"{attr}: cannot read {item!r}; write {attr}=\"field=value,field2=value2\"")
        if key in pairs:
            raise PitfleetError(f"{attr}: field {key} is given twice; keep one")
        pairs[key] = value
    return pairs


def _matches(value: Any, wanted: str) -> bool:
    """Whether a row's field equals a ``where`` value: a string as written, a number by value, a bool as
    true/false."""
    if isinstance(value, bool):
        return wanted.lower() == str(value).lower()
    if isinstance(value, (int, float)):
        try:
            return float(wanted) == float(value)
        except ValueError:
            return False
    return isinstance(value, str) and value == wanted


def _formats(value: float, spec: str) -> bool:
    try:
        format(value, spec)
    except ValueError:
        return False
    return True


def _cell(value: Any, spec: str | None) -> str:
    if value is None:
        return "-"
    if isinstance(value, list):
        if any(isinstance(item, (list, dict)) for item in value):
            raise PitfleetError(f"its value {value!r} is a list of lists or objects; show a field of scalars")
        return " ".join(_cell(item, spec) for item in value) or "-"
    if spec is not None:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise PitfleetError(f"its value {value!r} is not a number, so format= does not apply")
        return format(value, spec)
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,d}"
    if isinstance(value, float):
        return format(value, FLOAT_FORMAT) if math.isfinite(value) else str(value)
    if isinstance(value, str):
        return value.replace("|", "\\|").replace("\n", " ")
    raise PitfleetError(f"its value {value!r} is not a string, number or bool")


def _table(src: _Source) -> list[str]:
    """Chosen fields of JSON-lines rows as a markdown table (see the module doc)."""
    fields = _names(src, "fields") if "fields" in src.block.attrs else []
    if not fields:
        raise PitfleetError('the table block needs fields=a,b,c, the row fields to show, in order')
    if len(fields) > MAX_TABLE_FIELDS:
        raise PitfleetError(f"fields names {len(fields)} columns; at most {MAX_TABLE_FIELDS}")
    bad = [f for f in fields if not _FIELD.fullmatch(f)]
    if bad:
        raise PitfleetError(f"fields: {bad[0]!r} is not a field name; give the rows' keys, comma-separated")
    labels = _names(src, "labels") if "labels" in src.block.attrs else fields
    if len(labels) != len(fields):
        raise PitfleetError(f"labels gives {len(labels)} labels for {len(fields)} fields; give one label per field")
    formats = _pairs(src, "format")
    for field, spec in formats.items():
        if field not in fields:
            raise PitfleetError(f"format: {field} is not one of fields; format only the fields shown")
        if not any(_formats(sample, spec) for sample in (1234.5678, 1234)):
            raise PitfleetError(f"format: {spec!r} of {field} is not a number format; write e.g. {field}=.2f or "
                                f"{field}=,d")
    where = _pairs(src, "where")
    missing = src.block.attrs.get("missing")
    if missing is not None and not 0 < len(missing) <= MAX_MISSING_CHARS:
        raise PitfleetError(f"missing= is {len(missing)} characters; give 1 to {MAX_MISSING_CHARS}, e.g. missing=-")
    kept: list[tuple[Path, int, dict[str, Any]]] = []
    for path in src.paths:
        if path.is_dir():
            raise PitfleetError(f"source {src.name(path)} is a folder; give JSON-lines rows files")
        for number, row in enumerate(src.rows(path), 1):
            if all(key in row and _matches(row[key], value) for key, value in where.items()):
                kept.append((path, number, row))
    if not kept:
        condition = f" match where={src.block.attrs['where']!r}" if where else ""
        raise PitfleetError(f"no row of the source{condition}; fix where= or the source")
    if len(kept) > MAX_TABLE_ROWS:
        raise PitfleetError(f"{len(kept)} rows would be shown; at most {MAX_TABLE_ROWS}: narrow them with where=")
    body = []
    for path, number, row in kept:
        cells = []
        for field in fields:
            if field not in row and missing is not None:
                cells.append(_cell(missing, None))
                continue
            if field not in row:
                raise PitfleetError(f"row {number} of {src.name(path)} has no field {field}; drop it from fields or "
                                    "narrow the rows with where=")
            try:
                cells.append(_cell(row[field], formats.get(field)))
            except (PitfleetError, ValueError) as err:
                raise PitfleetError(f"field {field} of row {number} of {src.name(path)}: "
                                    f"{str(err) or 'its format does not fit its value'}; fix the row or "
                                    "format=") from None
        body.append("| " + " | ".join(cells) + " |")
    numeric = [all(row.get(f) is None or (isinstance(row[f], (int, float)) and not isinstance(row[f], bool))
                   for _, _, row in kept) for f in fields]
    rows = [row for _, _, row in kept]
    return [src.header([r.get("revision") for r in rows], [r.get("date") for r in rows]), "",
            "| " + " | ".join(label.replace("|", "\\|") for label in labels) + " |",
            "|" + "".join("---:|" if n else "---|" for n in numeric), *body]


# -- report ----------------------------------------------------------------------------------------------------


def _report(src: _Source) -> list[str]:
    from pitfleet.experiments.report import FIGURES, section_markdown

    if len(src.paths) != 1 or not src.paths[0].is_dir():
        raise PitfleetError("source must be one folder of pitfleet reproduce (its --out DIR, with the <suite>.jsonl "
                            "rows)")
    folder = src.paths[0]
    section = src.attr("section", "summary")
    claims = src.attr("claims", "no")
    if claims not in ("yes", "no"):
        raise PitfleetError(f"claims={claims!r}: write claims=yes or claims=no")
    if claims == "yes" and section != "summary":
        raise PitfleetError("claims=yes belongs to section=summary; drop it")
    lines, revisions, figures = section_markdown(folder, section, claims == "yes", src.link(folder / FIGURES))
    missing = [name for name in figures if not (folder / FIGURES / name).is_file()]
    if missing:
        raise PitfleetError(f"{src.name(folder)}/{FIGURES}/{missing[0]} does not exist; run pitfleet report "
                            f"{src.name(folder)} and commit its figures")
    return [src.header(revisions), "", *lines]


KINDS: dict[str, _Kind] = {
    "study": _Kind(_study, frozenset()),
    "ablation": _Kind(_ablation, frozenset({"labels", "cell"})),
    "paired": _Kind(_paired, frozenset({"baseline", "policies"})),
    "runs": _Kind(_runs, frozenset({"levels"})),
    "service": _Kind(_service, frozenset()),
    "dispatchers": _Kind(_dispatchers, frozenset({"mine", "table", "baselines"})),
    "report": _Kind(_report, frozenset({"section", "claims"})),
    "table": _Kind(_table, frozenset({"fields", "labels", "where", "format", "missing"})),
}


# -- pages -----------------------------------------------------------------------------------------------------


def readme_page(root: Path) -> Path | None:
    """The repository's ``README.md`` when the results folder is ``REPO/docs/results`` and the README holds a
    start marker; else None. Its blocks' sources are resolved relative to the results folder."""
    if root.parent.name != "docs":
        return None
    readme = root.parent.parent / README
    if not readme.is_file() or _START.search(_read_page(readme)) is None:
        return None
    return readme


def _read_page(page: Path) -> str:
    if page.stat().st_size > MAX_PAGE_BYTES:
        raise PitfleetError(f"{page.name} is larger than {MAX_PAGE_BYTES:,} bytes; split the page")
    try:
        return page.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise PitfleetError(f"{page.name} is not UTF-8 text; save it as UTF-8") from None


def render_page(page: Path, text: str, root: Path) -> tuple[str, list[Stale], int]:
    """A page's text with every generated block rebuilt; the blocks that differed; how many blocks it has."""
    lines = text.split("\n")
    blocks = parse_blocks(page, lines)
    stale: list[Stale] = []
    out: list[str] = []
    position = 0
    for block in blocks:
        body = generate(block, root)
        out += lines[position:block.start]
        if lines[block.start:block.end] != body:
            stale.append(Stale(page, block.line, block.kind, block.attrs["source"]))
        out += body
        position = block.end
    out += lines[position:]
    return "\n".join(out), stale, len(blocks)


def update_docs(docs: str | Path = DEFAULT_DOCS, *, check: bool = False) -> DocsOutcome:
    """Rebuild the generated blocks of every page (``*.md``) of a results folder from their rows.

    The repository's README is one of the pages when it holds blocks (:func:`readme_page`).

    Args:
        docs: the results folder; every block's rows must lie inside it.
        check: rewrite nothing; the outcome lists the stale blocks.

    Returns:
        Pages and blocks seen, the stale blocks (before the rewrite), the pages rewritten.

    Raises:
        PitfleetError: no such folder, a bad marker or attribute, missing or malformed rows (one line each).
    """
    from pitfleet._io import atomic_write_text

    root = Path(docs)
    if not root.is_dir():
        raise PitfleetError(f"--docs: {root} is not a folder; give the results folder (default {DEFAULT_DOCS})")
    root = root.resolve()
    pages = sorted(root.glob("*.md"))
    if not pages:
        raise PitfleetError(f"--docs: {docs} holds no .md page; give the results folder (default {DEFAULT_DOCS})")
    readme = readme_page(root)
    if readme is not None:
        pages.append(readme)
    rendered: list[tuple[Path, str, str]] = []
    stale: list[Stale] = []
    blocks = 0
    for page in pages:  # every page is rendered (and every error found) before any is written
        text = _read_page(page)
        new, page_stale, count = render_page(page, text, root)
        rendered.append((page, text, new))
        stale += page_stale
        blocks += count
    rewritten = []
    if not check:
        for page, text, new in rendered:
            if new != text:
                atomic_write_text(page, new)
                rewritten.append(page)
    return DocsOutcome(len(pages), blocks, stale, rewritten)


__all__ = ["DEFAULT_DOCS", "KINDS", "README", "Block", "DocsOutcome", "Stale", "generate", "parse_blocks",
           "readme_page", "render_page", "short_policy", "update_docs"]
