"""End to end ``pitfleet mine ...``: in-process through ``main`` and as a real process for exit codes and stderr."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from pitfleet.cli import main
from pitfleet.mine import Terrain, ascii_map, dumps_mine, load_mine, preset

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png_picture(path: Path | str, min_width: int = 100, min_height: int = 100) -> None:
    """The file is a PNG that decodes to a picture of at least that size with something drawn on it."""
    from matplotlib import image

    assert Path(path).read_bytes()[:8] == PNG_SIGNATURE, path
    pixels = image.imread(path)
    assert pixels.shape[0] >= min_height and pixels.shape[1] >= min_width, pixels.shape
    colours = np.unique(pixels.reshape(-1, pixels.shape[-1]), axis=0)
    assert len(colours) >= 4, f"{path}: only {len(colours)} colours, a blank picture"


def run_main(argv: Sequence[str], capsys) -> tuple[int, str, str]:
    """Call ``main`` in-process; argparse errors leave through SystemExit, so catch that too."""
    try:
        code = main(list(argv))
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


def run_cli(*args: str, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pitfleet.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=180, check=False,
    )


def assert_one_line_error(err: str, *phrases: str) -> None:
    assert "Traceback" not in err, err
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    assert lines[0].startswith("pitfleet"), err
    assert ": error: " in lines[0], err
    for phrase in phrases:
        assert phrase in lines[0], err


def broken_mine_text() -> str:
    text = dumps_mine(preset("simple", 1))
    assert text.count("payload_t = 137.0") == 1
    return text.replace("payload_t = 137.0", "payload_t = -5.0")


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A scratch folder as the current directory, with a good and a broken mine file, a folder and a plain file."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "160")  # rich tables at a fixed, roomy width
    (tmp_path / "good.toml").write_text(dumps_mine(preset("simple", 1)), encoding="utf-8")
    (tmp_path / "broken.toml").write_text(broken_mine_text(), encoding="utf-8")
    (tmp_path / "folder").mkdir()
    (tmp_path / "out.toml").mkdir()  # a folder whose name looks like a mine file
    (tmp_path / "afile.txt").write_text("not a folder\n", encoding="utf-8")
    return tmp_path


# --- mine show ---------------------------------------------------------------------------------------------
def test_show_preset_prints_map_and_tables(workdir, capsys):
    code, out, err = run_main(["mine", "show", "moderate", "--test-set", "2"], capsys)
    assert (code, err) == (0, "")
    mine = preset("moderate", 2)
    rows, cols = mine.grid.shape
    assert f"{mine.name}  {rows} x {cols} cells of {mine.grid.cell_size_m:g} m" in out
    lines = out.splitlines()
    assert ascii_map(mine).splitlines() == lines[lines.index(ascii_map(mine).splitlines()[0]):][:rows]
    for title in ("Sites", f"Fleet: {mine.n_trucks} trucks", "Road cells by terrain", "Grade histogram", "events:"):
        assert title in out
    for site in mine.sites:
        assert re.search(rf"│ {site.symbol}\s+│ {re.escape(site.name)}\s+│", out), site
    for entry in mine.fleet:
        assert re.search(rf"│ {entry.truck_type}\s+│ {entry.count}\s+│", out), entry
    road = mine.grid.kind == 2
    for terrain in Terrain:
        cells = int(np.sum(road & (mine.grid.terrain == int(terrain))))
        assert re.search(rf"│ {terrain.name.lower()}\s+│ {cells}\s+│", out), terrain


def test_show_defaults_to_test_set_1(workdir, capsys):
    default = run_main(["mine", "show", "simple"], capsys)
    first = run_main(["mine", "show", "simple", "--test-set", "1"], capsys)
    assert default == first
    assert default[0] == 0 and "simple-1" in default[1]


def test_show_mine_file(workdir, capsys):
    code, out, err = run_main(["mine", "show", "good.toml"], capsys)
    assert (code, err) == (0, "")
    mine = preset("simple", 1)
    for row in ascii_map(mine).splitlines():
        assert row in out.splitlines()
    assert f"Fleet: {mine.n_trucks} trucks" in out


def test_show_names_truck_types_at_80_columns(workdir, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    code, out, _ = run_main(["mine", "show", "moderate", "--test-set", "2"], capsys)
    assert code == 0
    for entry in preset("moderate", 2).fleet:
        assert entry.truck_type in out


WIDE_WIDTH = 120
WIDE_MINE = f'''\
[mine]
name = "wide"
cell_size_m = 20.0

[map]
cells = """
{"#" * WIDE_WIDTH}
#A{"." * (WIDE_WIDTH - 4)}P#
{"#" * WIDE_WIDTH}
"""

[[loaders]]
symbol = "A"
material = "ore"
bucket_t = 30.0
pass_time_s = 30.0

[[dumps]]
symbol = "P"
kind = "crusher"

[[truck_types]]
name = "class_90t"
payload_t = 90.7
empty_mass_t = 72.5
power_kw = 758.0
max_speed_kmh = 67.0
max_grade_pct = 15.0
fuel_tank_l = 1136.0
idle_burn_lph = 18.0

[[fleet]]
truck_type = "class_90t"
count = 1
'''


def test_show_keeps_wide_map_rows_whole_when_piped(tmp_path):
    (tmp_path / "wide.toml").write_text(WIDE_MINE, encoding="utf-8")
    env = {key: value for key, value in os.environ.items() if key not in ("COLUMNS", "LINES")}
    result = run_cli("mine", "show", "wide.toml", cwd=tmp_path, env=env)
    assert result.returncode == 0, result.stderr
    mine = load_mine(tmp_path / "wide.toml")
    for row in ascii_map(mine).splitlines():
        assert row in result.stdout.splitlines()


# --- mine validate -----------------------------------------------------------------------------------------
def test_validate_good_file(workdir, capsys):
    code, out, err = run_main(["mine", "validate", "good.toml"], capsys)
    assert (code, err) == (0, "")
    assert out.startswith("good.toml: valid mine 'simple-1': 19 x 27 cells, 3 loaders, 2 dumps, 6 trucks")


def test_validate_broken_file(workdir, capsys):
    code, out, err = run_main(["mine", "validate", "broken.toml"], capsys)
    assert code == 2
    assert out == ""
    assert_one_line_error(err, "truck_types[0].payload_t", "must be positive, got -5")


def test_validate_broken_file_subprocess(workdir):
    result = run_cli("mine", "validate", "broken.toml", cwd=workdir)
    assert result.returncode == 2
    assert result.stdout == ""
    assert_one_line_error(result.stderr, "truck_types[0].payload_t", "must be positive")


def test_validate_good_file_subprocess(workdir):
    result = run_cli("mine", "validate", "good.toml", cwd=workdir)
    assert (result.returncode, result.stderr) == (0, "")
    assert "valid mine 'simple-1'" in result.stdout


# --- mine render -------------------------------------------------------------------------------------------
def test_render_preset_writes_png(workdir, capsys):
    (workdir / "tmp").mkdir()  # an output's folder is never created (see test_output_folder_must_exist)
    code, out, err = run_main(["mine", "render", "moderate", "-o", "tmp/x.png"], capsys)
    assert (code, err) == (0, "")
    png = workdir / "tmp" / "x.png"
    assert_png_picture(png, preset("moderate", 1).grid.shape[1], preset("moderate", 1).grid.shape[0])
    assert out.strip() == "wrote tmp/x.png"
    assert sorted(p.name for p in png.parent.iterdir()) == ["x.png"]  # no temporary file left behind


def test_render_mine_file_writes_png(workdir, capsys):
    code, _, err = run_main(["mine", "render", "good.toml", "--output", "good.png"], capsys)
    assert (code, err) == (0, "")
    assert_png_picture(workdir / "good.png", 10, 10)


# --- mine export -------------------------------------------------------------------------------------------
def test_export_round_trips_preset(workdir, capsys):
    (workdir / "tmp").mkdir()
    code, out, err = run_main(["mine", "export", "simple", "--test-set", "3", "-o", "tmp/m.toml"], capsys)
    assert (code, err) == (0, "")
    assert out.strip() == "wrote tmp/m.toml"
    assert load_mine(workdir / "tmp" / "m.toml") == preset("simple", 3)


def test_export_refuses_to_overwrite_without_force(workdir, capsys):
    target = workdir / "m.toml"
    target.write_text("# precious\n", encoding="utf-8")
    code, out, err = run_main(["mine", "export", "simple", "-o", "m.toml"], capsys)
    assert code == 2
    assert out == ""
    assert_one_line_error(err, "-o", "already exists", "--force")
    assert target.read_text(encoding="utf-8") == "# precious\n"

    code, _, err = run_main(["mine", "export", "simple", "--test-set", "3", "-o", "m.toml", "--force"], capsys)
    assert (code, err) == (0, "")
    assert load_mine(target) == preset("simple", 3)


def test_export_overwrite_subprocess(workdir):
    first = run_cli("mine", "export", "difficult", "-o", "d.toml", cwd=workdir)
    assert (first.returncode, first.stderr) == (0, "")
    again = run_cli("mine", "export", "difficult", "--test-set", "2", "-o", "d.toml", cwd=workdir)
    assert again.returncode == 2
    assert_one_line_error(again.stderr, "already exists", "--force")
    assert load_mine(workdir / "d.toml") == preset("difficult", 1)
    forced = run_cli("mine", "export", "difficult", "--test-set", "2", "-o", "d.toml", "--force", cwd=workdir)
    assert (forced.returncode, forced.stderr) == (0, "")
    assert load_mine(workdir / "d.toml") == preset("difficult", 2)


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
def test_export_file_mode_follows_umask(workdir, capsys):
    old = os.umask(0o022)
    try:
        code, _, err = run_main(["mine", "export", "simple", "-o", "shared.toml"], capsys)
    finally:
        os.umask(old)
    assert (code, err) == (0, "")
    assert (workdir / "shared.toml").stat().st_mode & 0o777 == 0o644


# --- user errors: exit 2 and one line on stderr ------------------------------------------------------------
USER_ERRORS = [
    pytest.param(["mine", "show", "moderate", "--test-set", "13"], ("--test-set", "1..12, got 13"), id="test-set-13"),
    pytest.param(["mine", "show", "moderate", "--test-set", "abc"], ("--test-set", "got 'abc'"), id="test-set-abc"),
    pytest.param(["mine", "show", "moderate", "--test-set", "0"], ("--test-set", "1..12, got 0"), id="test-set-0"),
    pytest.param(["mine", "export", "simple", "--test-set", "13", "-o", "x.toml"], ("--test-set", "1..12"),
                 id="export-test-set-13"),
    pytest.param(["mine", "render", "simple", "--test-set", "2.5", "-o", "x.png"], ("--test-set", "'2.5'"),
                 id="render-test-set-decimal"),
    pytest.param(["mine", "show", "nope"], ("'nope' is neither a preset nor a mine file", "simple, moderate"),
                 id="show-unknown-preset"),
    pytest.param(["mine", "render", "nope", "-o", "x.png"], ("'nope' is neither a preset",), id="render-unknown"),
    pytest.param(["mine", "export", "nope", "-o", "x.toml"], ("preset", "unknown preset 'nope'"),
                 id="export-unknown-preset"),
    pytest.param(["mine", "export", "good.toml", "--test-set", "2", "-o", "x.toml"],
                 ("--test-set", "applies to presets only"), id="export-test-set-with-file"),
    pytest.param(["mine", "show", "missing.toml"], ("'missing.toml' is neither",), id="show-missing-file"),
    pytest.param(["mine", "validate", "missing.toml"], ("missing.toml: no such file",), id="validate-missing-file"),
    pytest.param(["mine", "validate", "folder"], ("folder: cannot be read",), id="validate-folder"),
    pytest.param(["mine", "show", "broken.toml"], ("truck_types[0].payload_t",), id="show-broken-file"),
    pytest.param(["mine", "show", "good.toml", "--test-set", "2"], ("--test-set", "applies to presets only"),
                 id="show-test-set-with-file"),
    pytest.param(["mine", "render", "good.toml", "--test-set", "2", "-o", "x.png"],
                 ("--test-set", "applies to presets only"), id="render-test-set-with-file"),
    pytest.param(["mine", "show", "--bogus", "simple"], ("unrecognized arguments: --bogus",), id="wrong-flag"),
    pytest.param(["mine", "validate", "good.toml", "--test-set", "2"], ("unrecognized arguments: --test-set",),
                 id="validate-has-no-test-set"),
    pytest.param(["mine", "export", "simple"], ("-o/--output",), id="export-without-output"),
    pytest.param(["mine", "frobnicate"], ("invalid choice: 'frobnicate'",), id="unknown-subcommand"),
    pytest.param(["mine"], ("mine_command",), id="no-subcommand"),
    pytest.param([], ("command",), id="no-command"),
    pytest.param(["mine", "render", "simple", "-o", "x.txt"], ("-o", "should end in .png"), id="render-not-png"),
    pytest.param(["mine", "export", "simple", "-o", "x.png"], ("-o", "should end in .toml"), id="export-not-toml"),
    pytest.param(["mine", "export", "simple", "-o", "out.toml"], ("-o", "is a folder"), id="export-to-folder"),
    pytest.param(
        ["mine", "export", "simple", "-o", "afile.txt/m.toml"], ("-o",), id="export-under-a-file",
    ),
    pytest.param(
        ["mine", "render", "simple", "-o", "afile.txt/x.png"], ("-o",), id="render-under-a-file",
    ),
]


@pytest.mark.parametrize(("argv", "phrases"), USER_ERRORS)
def test_user_error_exits_2_with_one_line(workdir, capsys, argv: list[str], phrases: tuple[str, ...]):
    code, out, err = run_main(argv, capsys)
    assert code == 2, err
    assert out == ""
    assert_one_line_error(err, *phrases)


@pytest.mark.parametrize("name", ["simple", "missing.toml"])
def test_validate_hint_does_not_offer_presets(workdir, capsys, name: str):
    code, _, err = run_main(["mine", "validate", name], capsys)
    assert code == 2
    assert_one_line_error(err, name)
    assert "preset" not in err, err


@pytest.mark.parametrize(
    "argv",
    [
        pytest.param(["mine", "show", "moderate", "--test-set", "13"], id="test-set-13"),
        pytest.param(["mine", "show", "moderate", "--test-set", "abc"], id="test-set-abc"),
        pytest.param(["mine", "show", "nope"], id="unknown-preset"),
        pytest.param(["mine", "show", "nonexistent.toml"], id="nonexistent-file"),
        pytest.param(["mine", "show", "good.toml", "--test-set", "2"], id="test-set-with-file"),
        pytest.param(["mine", "render", "simple", "--wrong-flag", "-o", "x.png"], id="wrong-flag"),
        pytest.param(
            ["mine", "export", "simple", "-o", "afile.txt/m.toml"], id="export-under-a-file",
        ),
    ],
)
def test_user_error_subprocess(workdir, argv: list[str]):
    result = run_cli(*argv, cwd=workdir)
    assert result.returncode == 2, result.stderr
    assert result.stdout == ""
    assert_one_line_error(result.stderr)


def test_version_and_help(capsys):
    code, out, _ = run_main(["--version"], capsys)
    assert code == 0 and out.startswith("pitfleet ")
    code, out, _ = run_main(["mine", "export", "--help"], capsys)
    assert code == 0 and "--force" in out


# --- names from a file are printed as text, never as rich markup or raw control characters ---------------------
EVIL_MINE = 'Evil [/bold] quarry\\nline two \\u001b[31mred'
"""TOML basic-string text of a hostile mine name: a closing markup tag, a newline and an ANSI colour escape"""
EVIL_SITE = 'Face [/x] shovel\\nA \\u001b[31m'
EVIL_TRUCK = 'class [/b]\\u001b[1m90t'
SHOWN_MINE = "Evil [/bold] quarry\\nline two \\x1b[31mred"
"""how the hostile mine name prints: the tag as text, the newline and ESC as visible escapes"""
SHOWN_SITE = "Face [/x] shovel\\nA \\x1b[31m"
SHOWN_TRUCK = "class [/b]\\x1b[1m90t"


def hostile_mine_text() -> str:
    """The small-quarry example with a hostile mine name, site name and truck type name."""
    root = Path(__file__).resolve().parents[2]
    text = (root / "examples" / "small-quarry.toml").read_text(encoding="utf-8")
    for old, new in (('name = "Small quarry"', f'name = "{EVIL_MINE}"'),
                     ('name = "Face shovel A"', f'name = "{EVIL_SITE}"'),
                     ('"class_90t"', f'"{EVIL_TRUCK}"')):
        assert old in text
        text = text.replace(old, new)
    return text


def assert_printed_as_text(out: str, *shown: str) -> None:
    assert "\x1b" not in out, out
    for text in shown:
        assert text in out, out


@pytest.fixture
def hostile(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder whose name holds markup, with the hostile mine file in it; the current directory is tmp_path."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "250")
    folder = tmp_path / "d[" / "x]"  # the path d[/x]/evil.toml
    folder.mkdir(parents=True)
    (folder / "evil.toml").write_text(hostile_mine_text(), encoding="utf-8")
    return folder / "evil.toml"


def test_show_prints_hostile_names_as_text(hostile, capsys):
    code, out, err = run_main(["mine", "show", "d[/x]/evil.toml"], capsys)
    assert (code, err) == (0, "")
    assert_printed_as_text(out, SHOWN_MINE, SHOWN_SITE, SHOWN_TRUCK)


def test_validate_prints_hostile_names_as_text(hostile, capsys):
    code, out, err = run_main(["mine", "validate", "d[/x]/evil.toml"], capsys)
    assert (code, err) == (0, "")
    assert "\x1b" not in out and out.count("\n") == 1, out
    assert out.startswith("d[/x]/evil.toml: valid mine")


def test_evaluate_prints_hostile_names_as_text(hostile, capsys):
    code, out, err = run_main(["evaluate", "--policy", "greedy,random", "--mine", "d[/x]/evil.toml", "--seeds", "0",
                               "--hours", "0.2", "--workers", "1", "--json", "rows.jsonl"], capsys)
    assert code == 0, err
    assert_printed_as_text(out, "d[/x]/evil.toml: mine file")
    assert len((hostile.parents[2] / "rows.jsonl").read_text(encoding="utf-8").splitlines()) == 2


def test_an_error_naming_a_hostile_path_stays_one_visible_line(hostile, capsys):
    code, out, err = run_main(["mine", "validate", "d[/x]/\x1b[31mmissing\n.toml"], capsys)
    assert (code, out) == (2, "")
    assert_one_line_error(err, "d[/x]/\\x1b[31mmissing\\n.toml", "no such file")
    assert "\x1b" not in err
    code, out, err = run_main(["mine", "show", "simple", "--bogus\x1b[2J"], capsys)
    assert code == 2
    assert_one_line_error(err, "--bogus\\x1b[2J")
    assert "\x1b" not in err


# --- output paths: one rule for every output flag ----------------------------------------------------------
OUTPUT_FLAGS = [
    pytest.param(["mine", "render", "simple", "-o", "{}.png"], "-o", ".png", id="render-o"),
    pytest.param(["mine", "export", "simple", "-o", "{}.toml"], "-o", ".toml", id="export-o"),
    pytest.param(["simulate", "--mine", "simple", "--hours", "0.1", "--json", "{}.json"], "--json", ".json",
                 id="simulate-json"),
    pytest.param(["simulate", "--mine", "simple", "--hours", "0.1", "--render", "{}.png"], "--render", ".png",
                 id="simulate-render"),
    pytest.param(["simulate", "--mine", "simple", "--hours", "0.1", "--trace", "{}.npz"], "--trace", ".npz",
                 id="simulate-trace"),
    pytest.param(["evaluate", "--policy", "greedy", "--mine", "simple", "--test-sets", "1", "--seeds", "0",
                  "--hours", "0.1", "--json", "{}.jsonl"], "--json", ".jsonl", id="evaluate-json"),
    pytest.param(["plot", "folder", "-o", "{}.png"], "-o", ".png", id="plot-o"),
    pytest.param(["gmm", "inspect", "run.pt", "-o", "{}.png"], "-o", ".png", id="gmm-inspect-o"),
    pytest.param(["gmm", "inspect", "run.pt", "--json", "{}.json"], "--json", ".json", id="gmm-inspect-json"),
]


@pytest.mark.parametrize(("argv", "flag", "suffix"), OUTPUT_FLAGS)
def test_output_folder_must_exist(workdir, capsys, argv, flag, suffix):
    code, out, err = run_main([a.format("no/dir/x") for a in argv], capsys)
    assert (code, out) == (2, "")
    assert_one_line_error(err, f"{flag}: folder no/dir does not exist", "create it first")
    assert not (workdir / "no").exists()


@pytest.mark.parametrize(("argv", "flag", "suffix"), OUTPUT_FLAGS)
def test_output_path_that_is_a_folder_is_refused(workdir, capsys, argv, flag, suffix):
    (workdir / f"dir{suffix}").mkdir()
    code, out, err = run_main([a.format("dir") for a in argv], capsys)
    assert (code, out) == (2, "")
    assert_one_line_error(err, f"{flag}: dir{suffix} is a folder")


@pytest.mark.parametrize(("argv", "flag", "suffix"), OUTPUT_FLAGS)
def test_output_folder_must_be_writable(workdir, capsys, monkeypatch, argv, flag, suffix):
    (workdir / "locked").mkdir()
    real_access = os.access

    def access(path, mode, *args, **kwargs):  # the test may run as root, who can write anywhere
        return False if Path(path).name == "locked" else real_access(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)
    code, out, err = run_main([a.format("locked/x") for a in argv], capsys)
    assert (code, out) == (2, "")
    assert_one_line_error(err, f"{flag}: folder locked is not writable")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="POSIX modes; root writes anywhere")
def test_output_folder_without_write_permission(workdir, capsys):
    locked = workdir / "locked"
    locked.mkdir(mode=0o555)
    try:
        code, _, err = run_main(["mine", "export", "simple", "-o", "locked/m.toml"], capsys)
    finally:
        locked.chmod(0o755)
    assert code == 2
    assert_one_line_error(err, "-o: folder locked is not writable")


def test_a_reader_that_stops_early_is_no_path_error():
    # pitfleet reproduce --list | head -1: the reader goes away before the listing is written
    proc = subprocess.Popen([sys.executable, "-m", "pitfleet", "reproduce", "--list"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert "error" not in err and "Traceback" not in err and "Exception" not in err, err
    assert proc.returncode == 141


def test_reproduce_on_ray_without_ray_is_refused_before_the_banner(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError, as where it is not installed
    out = tmp_path / "o"
    code, stdout, err = run_main(["reproduce", "--budget", "tiny", "--suites", "fleet", "--backend", "ray", "--out",
                                  str(out)], capsys)
    assert code == 2 and stdout == ""
    assert_one_line_error(err, "--backend", "pip install 'pitfleet[ray]'")
    assert not out.exists()  # nothing made for a run that cannot start


def test_reproduce_with_a_bad_progress_interval_is_refused_before_the_banner(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PITFLEET_PROGRESS_INTERVAL_S", "abc")
    out = tmp_path / "o"
    code, stdout, err = run_main(["reproduce", "--budget", "tiny", "--suites", "fleet", "--out", str(out)], capsys)
    assert code == 2 and stdout == ""
    assert_one_line_error(err, "PITFLEET_PROGRESS_INTERVAL_S", "'abc'")
    assert not out.exists()  # no folder of lock files left behind
