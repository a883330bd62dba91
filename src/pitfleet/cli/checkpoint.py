"""``pitfleet checkpoint upgrade``: rewrite a checkpoint of an older pitfleet in the current format."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pitfleet.errors import PitfleetError


def add_commands(commands: Any) -> None:
    """Add ``checkpoint upgrade`` to the top-level subparsers."""
    ck = commands.add_parser("checkpoint", help="convert checkpoints written by an older pitfleet")
    ck_commands = ck.add_subparsers(dest="checkpoint_command", required=True, metavar="COMMAND")
    up = ck_commands.add_parser("upgrade", help="rewrite an old checkpoint in the current format; this LOADS THE "
                                "FILE WITH PICKLE, which can run code embedded in it: upgrade only files you trust",
                                description="Rewrite a checkpoint of an older pitfleet (format 1, numpy arrays "
                                "inside) in the current format, which pitfleet loads without running code. This "
                                "command loads FILE with torch.load(weights_only=False), i.e. with pickle, which "
                                "runs any code embedded in the file: upgrade only checkpoints you trust (your own).")
    up.add_argument("file", help="the old checkpoint (.pt)")
    up.add_argument("-o", "--output", default=None, help="where to write it (default FILE.upgraded.pt beside it)")
    up.add_argument("--force", action="store_true", help="replace --output if it exists (-o FILE --force "
                    "upgrades in place)")
    up.set_defaults(handler=cmd_checkpoint_upgrade)


def cmd_checkpoint_upgrade(args: argparse.Namespace) -> int:
    from pitfleet.learn.checkpoint import upgrade_checkpoint

    source = Path(args.file)
    if source.is_dir():
        raise PitfleetError(f"checkpoint upgrade: {source} is a folder, not a checkpoint file; give the .pt file "
                            f"(e.g. {source / 'checkpoints' / 'last.pt'})")
    target = Path(args.output) if args.output else source.with_name(f"{source.stem}.upgraded.pt")
    if target.suffix != ".pt":
        raise PitfleetError(f"-o: {target} should end in .pt")
    if not target.parent.is_dir():
        raise PitfleetError(f"-o: {target.parent} does not exist; create the folder first")
    if target.exists() and not args.force:
        raise PitfleetError(f"-o: {target} already exists; choose another path or pass --force to replace it")
    upgrade_checkpoint(source, target)
    print(f"wrote {target} (checkpoint format 2: loads without running code)")
    return 0
