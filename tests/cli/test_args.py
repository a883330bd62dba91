"""The CLI's shared pieces: settings named as flags in one place, one family of validators, one console width."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from pitfleet.cli import args, tables
from pitfleet.cli.main import error_line
from pitfleet.errors import ConfigError, MineError, PitfleetError
from pitfleet.mine.presets import N_TEST_SETS

CLI_DIR = Path(args.__file__).resolve().parent


@pytest.mark.parametrize(("library", "printed"), [
    ("policy: unknown dispatcher 'x'; choose one of greedy", "--policy: unknown dispatcher 'x'; choose one of greedy"),
    ("run_dir: runs/a already holds a run; use `resume` to continue it or `force` to replace it",
     "--run-dir: runs/a already holds a run; use --resume to continue it or --force to replace it"),
    ("resume: a.pt was trained with n_agents 3; resume with the same `mine` and `trucks`",
     "--resume: a.pt was trained with n_agents 3; resume with the same --mine and --trucks"),
    ("test_set: applies to presets only, but a.toml is a mine file; drop `test_set`",
     "--test-set: applies to presets only, but a.toml is a mine file; drop --test-set"),
    ("config: a.toml does not exist; give the path of a TOML file",
     "--config: a.toml does not exist; give the path of a TOML file"),
    # a field that is not a flag keeps its name: a mine file's fields, a config's fields
    ("mine: 'x.toml' is neither a preset nor a mine file", "mine: 'x.toml' is neither a preset nor a mine file"),
    ("lr: must be positive", "lr: must be positive"),
    ("trucks: the fleet has 9000 trucks", "trucks: the fleet has 9000 trucks"),
])
def test_settings_print_as_their_flags(library: str, printed: str):
    assert args.as_flags(library) == printed
    assert error_line(PitfleetError(library)) == f"pitfleet: error: {printed}"


def test_library_errors_name_settings_not_flags(tmp_path):
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.learn import load_config
    from pitfleet.learn.run_dir import open_run
    from pitfleet.mine import dumps_mine, preset, resolve_mine

    with pytest.raises(ConfigError, match=r"^policy: unknown dispatcher 'nope'"):
        make_dispatcher("nope")
    with pytest.raises(ConfigError, match=r"^teacher: unknown dispatcher 'nope'"):
        make_dispatcher("nope", "teacher")
    with pytest.raises(ConfigError, match=r"^config: .* does not exist"):
        load_config(tmp_path / "missing.toml")
    file = tmp_path / "m.toml"
    file.write_text(dumps_mine(preset("simple", 1)), encoding="utf-8")
    with pytest.raises(MineError) as info:
        resolve_mine(str(file), 3)
    assert info.value.field == "test_set" and "--" not in str(info.value), str(info.value)
    with pytest.raises(ConfigError, match=r"^run_dir: .* to resume; drop `resume`$"), \
            open_run(tmp_path / "none", resume=True, force=False):
        pass
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "metrics.csv").write_text("step\n", encoding="utf-8")
    # a run stopped before its first checkpoint (Ctrl-C early): neither message sends the user to the other
    with pytest.raises(ConfigError, match=r"^run_dir: .* no checkpoints/last.pt to resume .*; use `force`"), \
            open_run(tmp_path / "taken", resume=True, force=False):
        pass
    with pytest.raises(ConfigError, match=r"^run_dir: .* a run, stopped before its first checkpoint; use `force`"), \
            open_run(tmp_path / "taken", resume=False, force=False):
        pass
    (tmp_path / "taken" / "checkpoints").mkdir()
    (tmp_path / "taken" / "checkpoints" / "last.pt").write_bytes(b"x")
    with pytest.raises(ConfigError, match=r"^run_dir: .* use `resume` to continue it or `force`"), \
            open_run(tmp_path / "taken", resume=False, force=False):
        pass


def test_one_family_of_whole_number_validators():
    test_set, seed, trucks = args.test_set, args.seed, args.positive_int("--trucks", maximum=2000)
    assert test_set("12") == N_TEST_SETS and seed("0") == 0 and trucks("2000") == 2000
    for parse, text, message in ((test_set, "13", "--test-set must be 1..12, got 13"),
                                 (test_set, "0", "--test-set must be 1..12, got 0"),
                                 (test_set, "x", "--test-set must be an integer 1..12, got 'x'"),
                                 (seed, "-3", "--seed must be 0 or more, got -3"),
                                 (seed, "x", "--seed must be a whole number, got 'x'"),
                                 (trucks, "0", "--trucks must be at least 1, got 0"),
                                 (trucks, "2001", "--trucks must be at most 2000, got 2001")):
        with pytest.raises(argparse.ArgumentTypeError) as info:
            parse(text)
        assert str(info.value) == message


def test_one_console_width_for_piped_output(monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    assert tables.console().width == tables.PIPED_WIDTH
    monkeypatch.setenv("COLUMNS", "97")
    assert tables.console().width == 97


def test_commands_are_thin_modules_with_one_console_rule():
    modules = sorted(CLI_DIR.glob("*.py"))
    assert {p.name for p in modules} >= {"__init__.py", "__main__.py", "main.py", "args.py", "tables.py", "mine.py",
                                         "simulate.py", "evaluate.py", "train.py", "gmm.py", "checkpoint.py"}
    for path in modules:
        text = path.read_text(encoding="utf-8")
        assert len(text.splitlines()) <= 350, f"{path.name} has {len(text.splitlines())} lines"
        if path.name != "tables.py":
            assert "Console(" not in text, f"{path.name} builds its own console; use tables.console()"
        assert ".replace(\"--" not in text, f"{path.name} rewrites a library message; name the setting instead"


@pytest.mark.parametrize("text", ["1_0", "\u0663", " 3", "3 ", "+", "", "0x10", "1e3", "١٢"])
def test_whole_numbers_are_plain_ascii_decimal(text):
    with pytest.raises(ValueError):
        args.strict_int(text)
    with pytest.raises(argparse.ArgumentTypeError, match="--trucks must be a whole number"):
        args.positive_int("--trucks", maximum=2000)(text)


@pytest.mark.parametrize("text", ["1_0", "\u0663", " 8", "8 ", "inf", "nan", "1e", ".", "0x1p3", "1,5"])
def test_numbers_are_plain_ascii_decimal(text):
    with pytest.raises(ValueError):
        args.strict_float(text)
    with pytest.raises(argparse.ArgumentTypeError, match="--hours must be a number"):
        args.hours(text)
    with pytest.raises(argparse.ArgumentTypeError, match="--minutes must be a number"):
        args.positive_float("--minutes")(text)


def test_plain_numbers_still_parse():
    assert args.strict_int("-7") == -7 and args.strict_int("+7") == 7 and args.strict_int("007") == 7
    assert [args.strict_float(t) for t in ("8", "-1.5", ".5", "5.", "1e-3", "2E+1")] == [8, -1.5, .5, 5, 1e-3, 20]
    assert args.hours("1.5") == 1.5


def test_one_seed_bound_for_every_seed_flag():
    from pitfleet.learn.config import MAX_SEED as CONFIG_MAX_SEED
    from pitfleet.ranges import MAX_SEED, parse_seeds

    assert MAX_SEED == CONFIG_MAX_SEED == 2**31 - 1
    assert args.seed(str(MAX_SEED)) == MAX_SEED
    with pytest.raises(argparse.ArgumentTypeError, match=r"at most 2147483647, got 2147483648 \(seeds are "
                                                         r"0\.\.2147483647\)"):
        args.seed("2147483648")
    with pytest.raises(PitfleetError, match=r"allowed: 0\.\.2147483647"):
        parse_seeds("2147483647-2147483648")


def test_run_folder_may_be_created_but_not_its_parent(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert args.run_folder("new", "--run-dir") == Path("new") and not Path("new").exists()  # train creates it
    with pytest.raises(PitfleetError, match=r"^--run-dir: folder no/dir does not exist; create it first"):
        args.run_folder("no/dir/run", "--run-dir")
    assert not Path("no").exists()
    # the default home of runs is ours: created when missing (only it, not the run folder)
    assert args.run_folder("runs/qmix-simple-seed0", "--run-dir") == Path("runs/qmix-simple-seed0")
    assert Path("runs").is_dir() and not Path("runs/qmix-simple-seed0").exists()
    with pytest.raises(PitfleetError, match=r"^--out: folder runs/a does not exist"):
        args.run_folder("runs/a/b", "--out")
    Path("afile").write_text("x\n", encoding="utf-8")
    with pytest.raises(PitfleetError, match=r"^--out: afile is a file, not a folder"):
        args.run_folder("afile", "--out")
    with pytest.raises(PitfleetError, match=r"^--out: afile is a file, not a folder"):
        args.run_folder("afile/x", "--out")


def test_library_run_folders_refuse_a_missing_parent(tmp_path):
    from pitfleet.experiments import gmm_sweep
    from pitfleet.learn.run_dir import open_run

    with pytest.raises(ConfigError, match=r"^run_dir: folder .*no.dir does not exist; create it first"), \
            open_run(tmp_path / "no" / "dir" / "run", resume=False, force=False):
        pass
    with pytest.raises(PitfleetError, match=r"^out: folder .*no.dir does not exist; create it first"):
        gmm_sweep("simple", [3], [0], tmp_path / "no" / "dir" / "x", steps=10)
    assert not (tmp_path / "no").exists()


def test_empty_values_are_refused_not_defaulted(capsys):
    from pitfleet.cli.main import build_parser

    parser = build_parser()
    for argv, flag in ((["evaluate", "--policy", "greedy", "--mine", "simple", "--test-sets", ""], "--test-sets"),
                       (["evaluate", "--policy", "greedy", "--mine", "simple", "--seeds", "  "], "--seeds"),
                       (["train", "--mine", "simple", "--run-dir", ""], "--run-dir"),
                       (["mine", "show", ""], "mine")):
        with pytest.raises(SystemExit) as info:
            parser.parse_args(argv)
        assert info.value.code == 2
        assert f"{flag}: empty value" in capsys.readouterr().err
    assert parser.parse_args(["evaluate", "--policy", "greedy", "--mine", "simple"]).test_sets is None


def test_version_alone(capsys):
    from pitfleet.cli.main import main

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.startswith("pitfleet ")
    for argv in (["--version", "x"], ["--vers", "simulate"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert "--version: takes no other arguments" in capsys.readouterr().err


def test_reproduce_mine_given_twice_keeps_every_file():
    from pitfleet.cli.main import build_parser

    args = build_parser().parse_args(["reproduce", "--mine", "a.toml", "--mine", "b.toml", "c.toml"])
    assert args.mine == ["a.toml", "b.toml", "c.toml"]  # the second --mine adds, it does not replace the first
