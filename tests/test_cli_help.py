"""The command line explains itself: every option has help text with its default,
every subcommand's help ends with examples and the files it writes, prefix
abbreviations are refused, ``python -m igtrack_jax`` is ``igtrack``, and the
packaged configs can be named."""

from __future__ import annotations

import argparse
import sys

import pytest

from helpers import run_igtrack
from igtrack_jax.app import cli, inputs

FLAGS_WITHOUT_DEFAULT = (
    argparse._StoreTrueAction,
    argparse._HelpAction,
    argparse._VersionAction,
    argparse._SubParsersAction,
)


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def test_every_option_has_help_with_its_default():
    """Walk the parser: each option that takes a value has help text, and it names
    its default unless the option is required or a positional."""
    subs = list(_subparsers(cli.build_parser()).items())
    # the second mode of `sweep`, selected by --grid, has a parser of its own
    subs.append(("sweep --grid", _subparsers(cli.build_parser(["sweep", "--grid"]))["sweep"]))
    assert len({id(p) for _, p in subs}) == len(subs)
    missing = []
    for name, sub in subs:
        assert sub.allow_abbrev is False, name
        assert "examples:" in (sub.epilog or ""), name
        assert "writes:" in (sub.epilog or ""), name
        for action in sub._actions:
            if isinstance(action, FLAGS_WITHOUT_DEFAULT):
                assert action.help, (name, action.dest)
                continue
            if not action.help:
                missing.append((name, action.dest, "no help"))
            elif action.option_strings and not action.required and "default" not in action.help:
                missing.append((name, action.dest, "no default"))
    assert not missing, missing


def test_abbreviations_are_refused(tmp_path, capsys):
    rc = cli.main(["run", "--trial", "10", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "--trial" in err
    assert not (tmp_path / "o").exists()


def test_python_dash_m_is_igtrack():
    out = run_igtrack("--help", check=True)
    assert "COMMAND" in out.stdout and "sweep" in out.stdout
    sub = run_igtrack("run", "--help", check=True)
    assert "(default: 200)" in sub.stdout and "examples:" in sub.stdout


def test_packaged_configs_by_name(capsys):
    assert cli.main(["configs"]) == 0
    out = capsys.readouterr().out
    for g in ("I", "II", "III", "IV"):
        assert f"group_{g}" in out
    path = inputs.resolve_config_path("group_III")
    assert path == inputs.packaged_config_path("III")
    assert inputs.resolve_config_path("III") == path
    values = inputs.load_run_toml("group_III")
    assert values["group"] == "III"
    with pytest.raises(inputs.ConfigError) as e:
        inputs.load_run_toml("group_V")
    assert e.value.field == "group_V"


def test_console_main_exits_with_mains_status_after_flushing(monkeypatch):
    """By default the executable exits as usual (``sys.exit``) with the status of ``main``,
    after flushing the streams; a closed stdout is not an error."""
    import io
    import os

    class Closed(io.StringIO):
        def flush(self):
            raise BrokenPipeError

    err = io.StringIO()
    monkeypatch.delenv("IGTRACK_FAST_EXIT", raising=False)
    monkeypatch.setattr(cli, "main", lambda: print("to stderr", file=sys.stderr) or 3)
    monkeypatch.setattr(os, "_exit", lambda status: (_ for _ in ()).throw(AssertionError))
    monkeypatch.setattr(sys, "stdout", Closed())
    monkeypatch.setattr(sys, "stderr", err)
    with pytest.raises(SystemExit) as info:
        cli.console_main()
    assert info.value.code == 3
    assert err.getvalue() == "to stderr\n"


def test_console_main_fast_exit_is_opt_in(monkeypatch):
    """``IGTRACK_FAST_EXIT=1`` skips the interpreter's teardown: ``os._exit`` with the
    status of ``main``, after flushing the streams (not under a profiler or tracer)."""
    import io
    import logging
    import os

    class Exited(Exception):
        pass

    def fake_exit(status):
        raise Exited(status)

    err = io.StringIO()
    monkeypatch.setenv("IGTRACK_FAST_EXIT", "1")
    monkeypatch.setattr(cli, "main", lambda: print("to stderr", file=sys.stderr) or 3)
    monkeypatch.setattr(os, "_exit", fake_exit)
    monkeypatch.setattr(logging, "shutdown", lambda: None)  # pytest's handlers stay open
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(sys, "gettrace", lambda: None)
    monkeypatch.setattr(sys, "getprofile", lambda: None)
    with pytest.raises(Exited) as info:
        cli.console_main()
    assert info.value.args == (3,)
    assert err.getvalue() == "to stderr\n"


def test_console_main_exits_normally_under_a_profiler(monkeypatch):
    """Under a profiler or tracer the interpreter shuts down as usual (``sys.exit``), so
    that the profiler can write its results."""
    import os

    monkeypatch.setenv("IGTRACK_FAST_EXIT", "1")
    monkeypatch.setattr(cli, "main", lambda: 2)
    monkeypatch.setattr(os, "_exit", lambda status: (_ for _ in ()).throw(AssertionError))
    monkeypatch.setattr(sys, "getprofile", lambda: object())
    with pytest.raises(SystemExit) as info:
        cli.console_main()
    assert info.value.code == 2
