"""``pitfleet serve`` and ``pitfleet fms``: user errors are one line with exit status 2; FastAPI stays optional."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pitfleet.cli.main import main


def run(capsys, *args: str) -> tuple[int, str]:
    code = main(list(args))
    return code, capsys.readouterr().err


def test_no_tokens_refuses_to_start(capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("PITFLEET_TOKENS", raising=False)
    monkeypatch.chdir(tmp_path)
    code, err = run(capsys, "serve", "--mine", "simple")
    assert code == 2 and err.count("\n") == 1
    assert "--tokens: no tokens are configured" in err and "--insecure-local" in err


def test_insecure_local_only_on_loopback(capsys, monkeypatch):
    monkeypatch.delenv("PITFLEET_TOKENS", raising=False)
    code, err = run(capsys, "serve", "--mine", "simple", "--insecure-local", "--host", "0.0.0.0")
    assert code == 2 and "--insecure-local: refused with --host 0.0.0.0" in err


@pytest.mark.parametrize(("tokens", "message"), [
    ("fms:short:read", "has a token of 5 characters"),
    ("fms:0123456789abcdef:fly", "choose from read, dispatch, admin"),
    ("just-a-token-0123456789", "is not name:token:scope,scope"),
    ("a:0123456789abcdef:read;a:0123456789abcdeg:read", "repeats the name"),
])
def test_malformed_tokens_are_named_without_echoing_them(capsys, monkeypatch, tokens, message):
    monkeypatch.setenv("PITFLEET_TOKENS", tokens)
    code, err = run(capsys, "serve", "--mine", "simple")
    assert code == 2 and message in err and "PITFLEET_TOKENS: entry" in err and err.count("\n") == 1
    assert "0123456789abcdef" not in err and "short" not in err.split("entry")[1]


def test_tokens_file_errors_name_the_flag(capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("PITFLEET_TOKENS", raising=False)
    path = tmp_path / "tokens"
    path.write_text("# the FMS\nfms:0123456789abcdef0:read,dispatch\nbroken\n")
    code, err = run(capsys, "serve", "--mine", "simple", "--tokens", str(path))
    assert code == 2 and "--tokens: entry 3 is not name:token:scope,scope" in err
    code, err = run(capsys, "serve", "--mine", "simple", "--tokens", str(tmp_path / "missing"))
    assert code == 2 and "check the path" in err


def test_unknown_policy_and_fallback_are_flag_errors(capsys, monkeypatch):
    monkeypatch.setenv("PITFLEET_TOKENS", "fms:0123456789abcdef0:read")
    code, err = run(capsys, "serve", "--mine", "simple", "--policy", "nope")
    assert code == 2 and err.startswith("pitfleet: error: --policy: unknown dispatcher 'nope'")
    code, err = run(capsys, "serve", "--mine", "simple", "--fallback", "nope")
    assert code == 2 and "--fallback: unknown dispatcher 'nope'" in err
    code, err = run(capsys, "serve", "--mine", "simple", "--policy", "sptf", "--policy-sha256", "ab" * 32)
    assert code == 2 and "--policy-sha256: pins a checkpoint" in err


def test_fms_checks_its_url(capsys):
    code, err = run(capsys, "fms", "--mine", "simple", "--url", "ftp://x")
    assert code == 2 and "--url: ftp://x is not an http(s) URL" in err


def test_without_the_serve_extra_the_commands_say_how_to_install_it(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "fastapi", None)  # import fastapi now raises ImportError
    for args in (("serve", "--mine", "simple", "--insecure-local"), ("fms", "--mine", "simple", "--url", "http://x")):
        code, err = run(capsys, *args)
        assert code == 2 and err == "pitfleet: error: serve: fastapi is not installed; pip install 'pitfleet[serve]'\n"


def test_the_core_never_imports_fastapi():
    script = ("import sys, pitfleet.sim, pitfleet.dispatch, pitfleet.experiments; "
              "from pitfleet.cli.main import build_parser; build_parser(); "
              "extras = ('fastapi', 'uvicorn', 'starlette', 'pydantic'); "
              "sys.exit(int(any(m.split('.')[0] in extras for m in sys.modules)))")
    assert subprocess.run([sys.executable, "-c", script], timeout=120).returncode == 0
