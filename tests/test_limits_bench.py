"""benchmarks/limits.py: a refused case is measured in its own processes and recorded as refused, with its error."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

from pitfleet._io import git_revision
from pitfleet.mine.limits import MAX_FILE_BYTES

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "limits.py"
FIELDS = {"bench", "case", "what", "seconds", "max_rss_mb", "outcome", "revision", "date", "load_average"}


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=60,
                          check=False)


def test_an_oversized_file_is_recorded_as_refused_and_appended(tmp_path):
    rows = tmp_path / "rows.jsonl"
    rows.write_text('{"bench": "earlier"}\n', encoding="utf-8")
    done = _run("--cases", "refuse-file-bytes", "--json", str(rows))
    assert done.returncode == 0, done.stderr
    printed = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(printed) == 1
    row = printed[0]
    assert set(row) >= FIELDS
    assert (row["bench"], row["case"], row["outcome"], row["expected"]) == ("limits", "refuse-file-bytes",
                                                                            "refused", "refused")
    assert f"is {6 * MAX_FILE_BYTES:,} bytes, more than the limit of {MAX_FILE_BYTES:,}" in row["error"]
    assert row["error"].startswith("mine.toml: ")  # the case's temporary folder is not in the row
    assert "\n" not in row["error"]
    assert 0 < row["seconds"] < row["process_s"] < row["timeout_s"]
    assert row["max_rss_mb"] > 10  # an interpreter with pitfleet imported, not the parent's rusage of nothing
    assert row["revision"] == git_revision(ROOT)
    assert row["date"][:10] == datetime.now(UTC).date().isoformat()
    kept = [json.loads(line) for line in rows.read_text(encoding="utf-8").splitlines()]
    assert kept == [{"bench": "earlier"}, row]


def test_an_unknown_case_is_one_line_and_status_2():
    done = _run("--cases", "refuse-file-bytes,no-such-case")
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]
    assert "--cases: unknown case 'no-such-case'; use names from --list" in done.stderr


def test_a_json_path_that_is_a_folder_is_refused_before_any_case(tmp_path):
    done = _run("--cases", "refuse-file-bytes", "--json", str(tmp_path))
    assert done.returncode == 2
    assert done.stdout == ""  # no case ran
    assert done.stderr.strip().splitlines() == [f"limits: --json: {tmp_path} is not a file; give a JSON-lines file "
                                                "to append the rows to"]


def test_a_crashing_case_is_recorded_and_the_run_goes_on(tmp_path):
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(  # the measured process of refuse-cells fails with a traceback
        "import sys\n"
        "if '--child' in sys.argv and 'refuse-cells' in sys.argv and 'measure' in sys.argv:\n"
        "    import pitfleet.mine\n"
        "    def broken(*args, **kwargs):\n"
        "        raise RuntimeError('injected failure')\n"
        "    pitfleet.mine.load_mine = broken\n", encoding="utf-8")
    rows = tmp_path / "rows.jsonl"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(hook), str(ROOT / "src")])}
    done = subprocess.run([sys.executable, str(SCRIPT), "--cases", "refuse-file-bytes,refuse-cells,refuse-rows",
                           "--json", str(rows)], capture_output=True, text=True, env=env, timeout=120, check=False)
    assert done.returncode == 1, done.stderr
    kept = [json.loads(line) for line in rows.read_text(encoding="utf-8").splitlines()]
    assert [(r["case"], r["outcome"]) for r in kept] == [("refuse-file-bytes", "refused"),
                                                         ("refuse-cells", "crashed"), ("refuse-rows", "refused")]
    assert "RuntimeError: injected failure" in kept[1]["error"] and str(tmp_path) not in kept[1]["error"]
    assert "1 case(s) crashed: refuse-cells" in done.stderr
