"""The ``battery-env`` command line as a newcomer meets it: help, the rl-extra message, demo.

The base install (no stable-baselines3) is simulated in a subprocess by a ``None`` entry in
``sys.modules``, which makes every import of the package fail as if it were not installed.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from agents.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
HAVE_SB3 = importlib.util.find_spec("stable_baselines3") is not None


def _subparsers(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in ap._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    return capsys.readouterr().out


def _run_without_sb3(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    prelude = "import sys; sys.modules['stable_baselines3'] = None\n"
    return subprocess.run(
        [sys.executable, "-c", prelude + code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_top_level_help_is_whole_sentences_and_lists_every_command(capsys):
    out = _help(["--help"], capsys)
    assert out.startswith("usage: battery-env")
    description = build_parser().description
    assert description.endswith(".") and description.count("(") == description.count(")")
    assert " ".join(description.split()[:6]) in " ".join(out.split())
    for cmd in ("demo", "reproduce", "train", "evaluate"):
        assert f"    {cmd}" in out, cmd


@pytest.mark.parametrize("cmd", ["demo", "reproduce", "train", "evaluate"])
def test_every_subcommand_is_named_battery_env_and_every_option_explained(cmd, capsys):
    out = _help([cmd, "--help"], capsys)
    assert out.startswith(f"usage: battery-env {cmd}")
    assert "python -m agents" not in out.splitlines()[0]
    sub = _subparsers(build_parser())[cmd]
    assert sub.prog == f"battery-env {cmd}"
    for action in sub._actions:
        if action.option_strings:
            assert action.help, (cmd, action.option_strings)
            if action.default not in (None, False, argparse.SUPPRESS) and "help" not in action.dest:
                assert f"(default: {action.default})" in " ".join(out.split()), action.dest


def test_train_env_lists_and_checks_the_registered_ids(capsys):
    ids = sorted(k for k in gym.registry if k.startswith("battery_env/"))
    assert len(ids) >= 3
    out = " ".join(_help(["train", "--help"], capsys).split())
    for env_id in ids:
        assert env_id in out
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "battery_env/Nope-v0", "--out", "x"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice" in err and "battery_env/FastCharge-v0" in err


def test_bad_json_argument_names_the_option(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--algo", "ppo", "--out", "x", "--env-kwargs", "[1, 2]"])
    assert exc.value.code == 2
    assert "--env-kwargs" in capsys.readouterr().err


@pytest.mark.parametrize("cmd", ["train", "evaluate"])
def test_base_install_says_to_install_the_rl_extra(cmd, tmp_path):
    argv = [cmd, "--algo", "ppo", "--out", str(tmp_path / "run")] if cmd == "train" else [cmd]
    res = _run_without_sb3(f"from agents.cli import main\nmain({argv!r})", tmp_path)
    assert res.returncode == 1, res.stderr
    assert 'pip install "battery_env[rl]"' in res.stderr
    assert f"battery-env {cmd} needs the" in res.stderr
    assert "Traceback" not in res.stderr and "ModuleNotFoundError" not in res.stderr
    assert not (tmp_path / "run").exists()


def test_base_install_help_of_train_still_works(tmp_path):
    res = _run_without_sb3("from agents.cli import main\nmain(['train', '--help'])", tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("usage: battery-env train")


def test_python_m_agents_train_on_the_base_install_names_the_extra(tmp_path):
    res = _run_without_sb3("import agents.train", tmp_path)
    assert res.returncode != 0
    assert 'pip install "battery_env[rl]"' in res.stderr
    assert "agents.train needs the" in res.stderr


def _captured_parser(monkeypatch, module_main, argv):
    """The ArgumentParser a module's ``main`` builds, caught at its ``parse_args`` call."""

    class Caught(Exception):
        pass

    seen = {}

    def parse_args(self, args=None, namespace=None):
        seen["parser"] = self
        raise Caught

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    with pytest.raises(Caught):
        module_main(argv)
    monkeypatch.undo()
    return seen["parser"]


@pytest.mark.skipif(not HAVE_SB3, reason="needs the rl extra (stable-baselines3)")
@pytest.mark.parametrize("cmd", ["train", "evaluate"])
def test_cli_options_equal_the_modules_own(cmd, monkeypatch):
    """battery-env train/evaluate forward their arguments to python -m agents.train/evaluate,
    which parse them again: the two parsers must accept the same options with the same
    defaults, so that the help shown is the truth."""
    if cmd == "train":
        from agents.train import _parser

        theirs = _parser()
    else:
        from agents.evaluate import main as evaluate_main

        theirs = _captured_parser(monkeypatch, evaluate_main, [])
    ours = _subparsers(build_parser())[cmd]

    def table(ap):
        return {
            a.dest: (tuple(a.option_strings), a.default, a.nargs, a.required, type(a).__name__)
            for a in ap._actions
            if a.option_strings and a.dest != "help"
        }

    assert table(ours) == table(theirs)
    for a in theirs._actions:  # where the module restricts the values, the CLI does alike
        if a.choices is not None:
            (mine,) = [b for b in ours._actions if b.dest == a.dest]
            assert tuple(mine.choices) == tuple(a.choices), a.dest


def test_demo_prints_the_whole_end_reason_and_labels_the_limits(tmp_path, capsys):
    from agents.cli import demo

    path = demo(tmp_path)
    assert path.is_file() and path.stat().st_size > 10_000
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| 7C discharge")]
    assert len(rows) == 1
    end = rows[0].rsplit("|", 2)[-2].strip()
    # the model leaves its domain: its message (variable, place, value, time) is printed whole
    assert end.startswith("ModelDomainError: ") and " at t = " in end and end.endswith(" s"), end
    assert "eta_s(L-)" in out and "c_e(0+)" in out  # the paper's notation, as in the figures
