"""Evaluate a checkpoint with parts of its learned correction switched off: which head makes its choices?

    python scripts/head_ablation.py CHECKPOINT --mine difficult --test-sets 8,11 --seeds 0-1 --trucks 16 \
        --json rows.jsonl

For each variant (``as-trained``; ``linear-zero``: the linear head's weights and bias set to 0;
``site-zero``: the site head's output layer set to 0) the checkpoint is evaluated greedily on the grid, on
common random numbers, and one row per shift is appended to ``--json`` (the rows of ``pitfleet evaluate``, with
``policy`` = ``<name>@<variant>``). With a residual prior, a head set to zero no longer moves any choice away
from the prior's, so the variant that restores the prior's tons names the head that made the losing choices.
With ``action_head = "shared"`` the linear head is one value added to every action alike: ``linear-zero`` then
changes no choice, and every departure is the site head's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import IO

import torch

from pitfleet._io import git_revision
from pitfleet.errors import PitfleetError
from pitfleet.experiments.evaluate import evaluate_policy
from pitfleet.learn import LearnedPolicy
from pitfleet.mine.presets import N_TEST_SETS
from pitfleet.ranges import parse_range

VARIANTS = ("as-trained", "linear-zero", "site-zero")


def ablated(checkpoint: Path, variant: str) -> LearnedPolicy:
    """The checkpoint's policy with ``variant``'s head set to zero (``as-trained``: untouched).

    Raises:
        PitfleetError: the checkpoint cannot be loaded, or ``site-zero`` of a checkpoint without a site head.
    """
    policy = LearnedPolicy.load(checkpoint)
    agent = policy.agent
    with torch.no_grad():
        if variant == "linear-zero":
            agent.fc2.weight.zero_()
            agent.fc2.bias.zero_()
        elif variant == "site-zero":
            if agent.site_head is None:
                raise PitfleetError(f"--variants: {checkpoint} has no site head; leave out site-zero")
            agent.site_head.out.weight.zero_()
    agent.freeze()
    return policy


def open_rows(path: Path) -> IO[str]:
    """``--json`` opened for appending before any shift runs, so a path that cannot be written costs nothing.

    Raises:
        PitfleetError: the path is a folder, its folder does not exist, or it cannot be written.
    """
    if path.is_dir():
        raise PitfleetError(f"--json: {path} is a folder; give the path of a .jsonl file")
    if not path.parent.is_dir():
        raise PitfleetError(f"--json: the folder of {path} does not exist; create it or give another path")
    try:
        return path.open("a", encoding="utf-8")
    except OSError as err:
        raise PitfleetError(f"--json: {path} cannot be written ({err.strerror or err}); "
                            "give a writable file path") from None


def main(argv: list[str] | None = None) -> int:
    """Run the ablation; 0 on success, 2 on bad input (one line on stderr)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--mine", default="difficult")
    parser.add_argument("--test-sets", default="7-12")
    parser.add_argument("--seeds", default="0-1")
    parser.add_argument("--hours", type=float, default=8.0)
    parser.add_argument("--trucks", type=int, default=None)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--name", default=None, help="the rows' policy name before @ (default: the file name)")
    parser.add_argument("--json", type=Path, required=True, help="rows are appended here")
    args = parser.parse_args(argv)
    try:
        variants = [v for v in args.variants.split(",") if v]
        if not variants:
            raise PitfleetError(f"--variants: give at least one of {', '.join(VARIANTS)}")
        unknown = [v for v in variants if v not in VARIANTS]
        if unknown:
            raise PitfleetError(f"--variants: unknown {unknown[0]!r}; use some of {', '.join(VARIANTS)}")
        if not 0 < args.hours <= 24:
            raise PitfleetError("--hours: give a shift length above 0 and at most 24")
        sets = parse_range(args.test_sets, name="--test-sets", low=1, high=N_TEST_SETS)
        seeds = parse_range(args.seeds, name="--seeds", low=0, high=10**9)
        name = args.name or args.checkpoint.name
        for variant in variants:  # every variant loads (site-zero needs a site head) before any shift runs
            ablated(args.checkpoint, variant)
        revision = git_revision()
        with open_rows(args.json) as out:
            for variant in variants:
                rows = evaluate_policy(ablated(args.checkpoint, variant), [args.mine], sets, seeds, args.hours,
                                       args.trucks, name=f"{name}@{variant}")
                out.writelines(json.dumps({**row, "revision": revision}) + "\n" for row in rows)
                out.flush()
                tons = sum(r["tons_delivered"] for r in rows) / len(rows)
                print(f"{variant}: {len(rows)} shifts, mean {tons:,.0f} t", flush=True)
    except (PitfleetError, OSError, ValueError) as err:
        print(f"head_ablation: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
