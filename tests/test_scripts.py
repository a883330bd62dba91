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


def test_head_ablation_zeroing_the_moved_head_gives_back_the_priors_tons(tmp_path):
    """A checkpoint whose per-action linear head was moved off zero: with that head zeroed the policy is its
    ``sptf`` prior again (decision window 0: the tons of ``sptf`` itself); bad input is one line, exit 2."""
    import torch

    from pitfleet.env import MineDispatchEnv
    from pitfleet.experiments.evaluate import evaluate_policy
    from pitfleet.learn import LearnConfig, Learner
    from pitfleet.learn.checkpoint import save_checkpoint
    from pitfleet.mine import preset

    cfg = LearnConfig(prior="sptf", action_head="per_action", hidden=16, site_head_width=8, mixer_embed=8,
                      hypernet_embed=16, decision_window_s=0.0)
    settings = cfg.env_config()
    env = MineDispatchEnv(preset("simple", 7), settings)
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    torch.manual_seed(0)
    with torch.no_grad():
        learner.agent.fc2.weight.add_(5.0 * torch.randn_like(learner.agent.fc2.weight))
    env_config = {"decision_window_s": 0.0, "hours": 1.0, "sensing_radius_cells": cfg.sensing_radius_cells,
                  "wait_action": cfg.wait_action, "suggest": "", "prior_features": settings.prior_features,
                  "prior_scale_s": settings.prior_scale_s}
    ckpt = save_checkpoint({"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": env_config,
                            "spec": env.spec.to_dict()}, tmp_path / "moved.pt")
    rows = tmp_path / "rows.jsonl"
    done = subprocess.run([sys.executable, str(SCRIPTS / "head_ablation.py"), str(ckpt), "--mine", "simple",
                           "--test-sets", "7", "--seeds", "0", "--hours", "0.5", "--json", str(rows)],
                          capture_output=True, text=True, check=True)
    tons = {r["policy"]: r["tons_delivered"] for r in map(json.loads, rows.read_text().splitlines())}
    assert set(tons) == {"moved.pt@as-trained", "moved.pt@linear-zero", "moved.pt@site-zero"}, done.stdout
    sptf = evaluate_policy("sptf", ["simple"], [7], [0], 0.5)[0]["tons_delivered"]
    assert tons["moved.pt@linear-zero"] == sptf != tons["moved.pt@as-trained"]
    assert tons["moved.pt@site-zero"] == tons["moved.pt@as-trained"]  # the site head was never moved
    bad = subprocess.run([sys.executable, str(SCRIPTS / "head_ablation.py"), str(ckpt), "--variants", "half",
                          "--json", str(rows)], capture_output=True, text=True)
    assert bad.returncode == 2 and "--variants: unknown 'half'" in bad.stderr and "Traceback" not in bad.stderr


def _plain_checkpoint(tmp_path: Path, **settings) -> Path:
    """An untrained checkpoint of ``settings`` on simple-7 (what ``head_ablation.py`` loads)."""
    import torch

    from pitfleet.env import MineDispatchEnv
    from pitfleet.learn import LearnConfig, Learner
    from pitfleet.learn.checkpoint import save_checkpoint
    from pitfleet.mine import preset

    cfg = LearnConfig(prior="sptf", hidden=16, site_head_width=8, mixer_embed=8, hypernet_embed=16, **settings)
    env_settings = cfg.env_config()
    env = MineDispatchEnv(preset("simple", 7), env_settings)
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    env_config = {"decision_window_s": env_settings.decision_window_s, "hours": 1.0,
                  "sensing_radius_cells": cfg.sensing_radius_cells, "wait_action": cfg.wait_action, "suggest": "",
                  "prior_features": env_settings.prior_features, "prior_scale_s": env_settings.prior_scale_s}
    return save_checkpoint({"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": env_config,
                            "spec": env.spec.to_dict()}, tmp_path / "plain.pt")


def _ablation(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPTS / "head_ablation.py"), *args, "--mine", "simple",
                           "--test-sets", "7", "--seeds", "0", "--hours", "0.1"], capture_output=True, text=True)


def test_head_ablation_refuses_bad_input_before_it_evaluates_anything(tmp_path):
    """Each mistake is one line naming the flag, exit 2, and no row written: nothing is evaluated first."""
    no_site = _plain_checkpoint(tmp_path, site_head=False)
    rows = tmp_path / "rows.jsonl"
    for args, says in (((str(no_site), "--variants", "", "--json", str(rows)), "--variants: give at least one"),
                       ((str(no_site), "--variants", ",", "--json", str(rows)), "--variants: give at least one"),
                       ((str(no_site), "--json", str(rows)), "--variants: "),  # site-zero, after as-trained
                       ((str(no_site), "--variants", "as-trained", "--json", str(tmp_path)), "--json: "),
                       ((str(no_site), "--variants", "as-trained", "--json", str(tmp_path / "none" / "r.jsonl")),
                        "--json: ")):
        bad = _ablation(*args)
        assert bad.returncode == 2, (args, bad.stdout, bad.stderr)
        assert bad.stderr.startswith(f"head_ablation: {says}") and bad.stderr.count("\n") == 1, (args, bad.stderr)
        assert "Traceback" not in bad.stderr and bad.stdout == "", (args, bad.stdout)
        assert not rows.exists() or rows.read_text() == "", args
    assert "site head" in _ablation(str(no_site), "--json", str(rows)).stderr
    assert not (tmp_path / "none").exists()


def test_oracle_pick_takes_the_best_policy_of_each_shift(tmp_path):
    rows = []
    for seed, (a, b, c) in enumerate(((100.0, 110.0, 90.0), (100.0, 95.0, 120.0), (100.0, 90.0, 80.0))):
        rows += [{"policy": p, "mine": "difficult", "test_set": 7, "seed": seed, "tons_delivered": t}
                 for p, t in (("base", a), ("x", b), ("y", c))]
    (tmp_path / "rows.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    out = subprocess.run([sys.executable, str(SCRIPTS / "oracle_pick.py"), str(tmp_path / "rows.jsonl"),
                          "--baseline", "base", "--policies", "base,x,y", "--policies", "x"],
                         capture_output=True, text=True, check=True).stdout
    both, only_x = (json.loads(line) for line in out.splitlines())
    assert both["shifts"] == 3 and both["diff_t"] == 10.0 and both["picks"] == {"x": 1, "y": 1, "base": 1}
    assert only_x["diff_t"] == -1.7 and only_x["picks"] == {"x": 3}
    bad = subprocess.run([sys.executable, str(SCRIPTS / "oracle_pick.py"), str(tmp_path / "rows.jsonl"),
                          "--baseline", "base", "--policies", "z"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--policies" in bad.stderr and "Traceback" not in bad.stderr
    (tmp_path / "broken.jsonl").write_text('{"policy": "base"}\n')
    bad = subprocess.run([sys.executable, str(SCRIPTS / "oracle_pick.py"), str(tmp_path / "broken.jsonl"),
                          "--baseline", "base", "--policies", "x"], capture_output=True, text=True)
    assert bad.returncode == 2 and "line 1: lacks mine" in bad.stderr and "Traceback" not in bad.stderr
