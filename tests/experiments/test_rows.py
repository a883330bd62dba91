"""RowFile: rows written one line at a time, resumed after a kill mid-line, refused from another grid or writer."""

from __future__ import annotations

import json
import os

import pytest

from pitfleet._io import ExclusiveLock, OutputLockedError
from pitfleet.errors import PitfleetError
from pitfleet.experiments import RowFile, grid_record

GRID = {"hours": 8.0, "trucks": None, "seeds": [0, 1, 2]}


def rows_of(n: int) -> list[dict]:
    return [{"name": f"r{i}", "seed": i % 3, "value": i / 7} for i in range(n)]


def open_rows(path, **kwargs) -> RowFile:
    kwargs.setdefault("grid", GRID)
    return RowFile(path, ("name", "seed"), kwargs.pop("grid"), what="--json", **kwargs)


def write_all(path, rows, **kwargs) -> None:
    with open_rows(path, **kwargs) as out:
        for row in rows:
            out.write(row)
        out.finish([(r["name"], r["seed"]) for r in rows])


def test_each_row_is_a_whole_line_in_the_file_as_soon_as_it_is_written(tmp_path):
    path = tmp_path / "rows.jsonl"
    with open_rows(path, extra={"revision": "abc"}) as out:
        for i, row in enumerate(rows_of(4), 1):
            written = out.write(row)
            lines = path.read_text().splitlines()
            assert len(lines) == i and json.loads(lines[-1]) == written
            assert written == {**row, "revision": "abc", "grid": grid_record(GRID)}


def test_resume_after_a_kill_mid_line_gives_the_uninterrupted_file(tmp_path):
    rows = rows_of(9)
    whole = tmp_path / "whole.jsonl"
    write_all(whole, rows)
    data = whole.read_bytes()
    cut = tmp_path / "cut.jsonl"
    lines = data.splitlines(keepends=True)
    cut.write_bytes(b"".join(lines[:4]) + lines[4][: len(lines[4]) // 2])  # killed while writing row 5
    notes: list[str] = []
    with open_rows(cut, resume=True, note=notes.append) as out:
        assert list(out.rows) == [(r["name"], r["seed"]) for r in rows[:4]] and out.resumed == 4
        assert len(notes) == 1 and "partial last line" in notes[0] and "\n" not in notes[0]
        for row in reversed(rows[4:]):  # the rest finish in another order (several workers)
            out.write(row)
        out.finish([(r["name"], r["seed"]) for r in rows])
    assert cut.read_bytes() == data


def test_a_file_of_another_grid_is_refused_and_left_as_it_was(tmp_path):
    path = tmp_path / "rows.jsonl"
    write_all(path, rows_of(3))
    with path.open("ab") as handle:
        handle.write(b'{"name": "r9", "se')  # a partial line: not dropped when the file is refused
    before = path.read_bytes()
    with pytest.raises(PitfleetError, match=r"another grid \(hours 8.0 in the file, 0.5 here\)"):
        open_rows(path, resume=True, grid={**GRID, "hours": 0.5}).open()
    with pytest.raises(PitfleetError, match=r"another grid \(seeds differ\)"):
        open_rows(path, resume=True, grid={**GRID, "seeds": [0, 1]}).open()
    with pytest.raises(PitfleetError, match="`force`"):
        open_rows(path, resume=True, grid={**GRID, "mines": ["x"]}).open()
    assert path.read_bytes() == before
    # and the lock is not left held by a refused open
    with ExclusiveLock(tmp_path / ".rows.jsonl.lock", "rows"):
        pass


@pytest.mark.parametrize(("line", "phrase"), [
    (b"not json\n", "not JSON"),
    (b"[1, 2]\n", "not a JSON object"),
    (b'{"name": "x"}\n', "no seed"),
    (b'{"name": "x", "seed": 1}\n', "not written by a resumable run"),
])
def test_a_damaged_line_before_the_last_is_refused(tmp_path, line, phrase):
    path = tmp_path / "rows.jsonl"
    write_all(path, rows_of(2))
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(lines[0] + line + lines[1])
    with pytest.raises(PitfleetError, match=phrase):
        open_rows(path, resume=True).open()


def test_a_repeated_row_is_refused(tmp_path):
    path = tmp_path / "rows.jsonl"
    write_all(path, rows_of(2))
    path.write_bytes(path.read_bytes() * 2)
    with pytest.raises(PitfleetError, match=r"line 3 .* repeats the row of line 1"):
        open_rows(path, resume=True).open()


def test_an_existing_file_needs_resume_or_force(tmp_path):
    path = tmp_path / "rows.jsonl"
    write_all(path, rows_of(3))
    with pytest.raises(PitfleetError, match=r"exists; pass `resume` .* or `force`"):
        open_rows(path).open()
    write_all(path, rows_of(1), force=True)
    assert len(path.read_text().splitlines()) == 1
    with open_rows(tmp_path / "new.jsonl", resume=True) as out:  # nothing to resume: start empty
        assert out.rows == {}
    assert not (tmp_path / "new.jsonl").exists()  # nothing was written


def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path):
    path = tmp_path / "rows.jsonl"
    with open_rows(path) as out:
        out.write(rows_of(1)[0])
        with pytest.raises(OutputLockedError, match=rf"--json .*rows.jsonl is in use by pid {os.getpid()}"):
            open_rows(path, resume=True).open()
    with open_rows(path, resume=True) as out:  # released on close
        assert out.resumed == 1


def test_a_link_to_the_file_is_the_same_output(tmp_path):
    path = tmp_path / "rows.jsonl"
    (tmp_path / "sub").mkdir()
    link, deep = tmp_path / "link.jsonl", tmp_path / "sub" / "rows.jsonl"
    link.symlink_to("rows.jsonl")
    deep.symlink_to("../rows.jsonl")
    with open_rows(path) as out:
        out.write(rows_of(1)[0])
        for other in (link, deep):  # another name of the same file: the same lock
            with pytest.raises(OutputLockedError, match=f"pid {os.getpid()}"):
                open_rows(other, force=True).open()
    with open_rows(link, force=True) as out:  # replacing through the link writes the file it names
        for row in rows_of(2):
            out.write(row)
        out.finish([tuple(r[f] for f in out.key_fields) for r in rows_of(2)])
    assert link.is_symlink() and len(path.read_text().splitlines()) == 2


def test_a_missing_folder_is_refused(tmp_path):
    with pytest.raises(PitfleetError, match="does not exist"):
        open_rows(tmp_path / "no" / "rows.jsonl").open()
    assert not (tmp_path / "no").exists()
