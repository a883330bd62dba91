"""The report scripts of scripts/: run as a user runs them, on rows written like `pitfleet evaluate --json`."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def _rows(path: Path) -> None:
    rows = []
    for test_set in (7, 8):
        for seed in range(3):
            base = 1000.0 * test_set + seed
            for policy, tons in (("random", base), ("runs/qmix-simple-seed0/checkpoints/best.pt", base + 100),
                                 ("runs/qmix_gmm-simple-seed0/checkpoints/best.pt", base + 40),
                                 ("runs/qmix_gmm-simple-seed0/checkpoints/last.pt", base + 900)):
                rows.append({"policy": policy, "mine": "simple", "test_set": test_set, "seed": seed,
                             "tons_delivered": tons})
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")


def test_algo_pairs_tables(tmp_path):
    _rows(tmp_path / "rows.jsonl")
    out = subprocess.run([sys.executable, str(SCRIPTS / "algo_pairs.py"), str(tmp_path / "rows.jsonl")],
                         capture_output=True, text=True, check=True).stdout
    assert "| qmix seed 0 |" in out and "| qmix_gmm seed 0 |" in out
    assert "| 0 | -60 ± 0 | 6 |" in out  # best.pt only: last.pt (+900) is left out
    assert "| -60 | -60 |" in out  # per test set
    bad = subprocess.run([sys.executable, str(SCRIPTS / "algo_pairs.py"), str(tmp_path / "none.jsonl")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "rows: cannot read" in bad.stderr and "Traceback" not in bad.stderr


def test_algo_pairs_names_a_row_without_the_fields_it_reads(tmp_path):
    (tmp_path / "rows.jsonl").write_text('{"policy": "random"}\n3\n')
    bad = subprocess.run([sys.executable, str(SCRIPTS / "algo_pairs.py"), str(tmp_path / "rows.jsonl")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "row 1" in bad.stderr and "lacks mine" in bad.stderr
    assert "Traceback" not in bad.stderr
