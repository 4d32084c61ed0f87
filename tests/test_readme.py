"""The README as a newcomer uses it: every python block runs as written in a fresh interpreter,
its commands exist, its argument names exist, and its paper table is the reproduction's own.

A block that needs the ``rl`` extra says so on its first line (``# needs the rl extra: ...``)
and is skipped only when stable-baselines3 is not installed; likewise ``# needs the ray
extra`` and Ray.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
HAVE_SB3 = importlib.util.find_spec("stable_baselines3") is not None
RL_MARK = "# needs the rl extra"
HAVE_RAY = importlib.util.find_spec("ray") is not None
RAY_MARK = "# needs the ray extra"
#: Wall-time limit per block [s] (the slowest, the zoo agent's governed episode, takes ~20 s).
TIMEOUT_S = 600


def _blocks(lang: str) -> list[tuple[int, str]]:
    """(line number, code) of every fenced block of ``lang`` in the README."""
    out = []
    for m in re.finditer(rf"^```{lang}\n(.*?)^```", README, flags=re.S | re.M):
        out.append((README[: m.start()].count("\n") + 1, m.group(1)))
    return out


PYTHON_BLOCKS = _blocks("python")


def _section(title: str) -> str:
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", README, flags=re.S | re.M)
    assert m, title
    return m.group(1)


def test_the_readme_has_the_blocks_it_promises():
    assert len(PYTHON_BLOCKS) >= 4
    marked = [code for _, code in PYTHON_BLOCKS if code.startswith(RL_MARK)]
    assert any("stable_baselines3" in c for c in marked)  # the Environments snippet
    assert any("agents.zoo" in c for c in marked)  # the zoo snippet
    for _, code in PYTHON_BLOCKS:  # every block that imports the rl extra says so
        if "stable_baselines3" in code or "agents.zoo" in code:
            assert code.startswith(RL_MARK), code.splitlines()[0]
        if "ray_recipes" in code or "import ray" in code:
            assert code.startswith(RAY_MARK), code.splitlines()[0]


@pytest.mark.parametrize(
    "line, code", PYTHON_BLOCKS, ids=[f"README.md:{n}" for n, _ in PYTHON_BLOCKS]
)
def test_python_block_runs_in_a_fresh_interpreter(line, code, tmp_path):
    if code.startswith(RL_MARK) and not HAVE_SB3:
        pytest.skip("needs the rl extra (stable-baselines3 is not installed)")
    if code.startswith(RAY_MARK) and not HAVE_RAY:
        pytest.skip("needs the ray extra (ray is not installed)")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    res = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert res.returncode == 0, f"README.md:{line}\n{res.stderr[-3000:]}"
    assert res.stdout.strip(), f"README.md:{line} printed nothing"  # every block shows a result


def test_every_battery_env_command_of_the_readme_parses():
    from agents.cli import build_parser

    cmds = []
    for _, code in _blocks("bash"):
        code = code.replace("\\\n", " ")  # line continuations
        for part in re.split(r"&&|\n", code):
            tokens = shlex.split(part, comments=True)
            if tokens[:1] == ["battery-env"]:
                cmds.append(tokens[1:])
    cmds += [shlex.split(c)[1:] for c in re.findall(r"`(battery-env [^`]*)`", README)]
    assert ["reproduce", "--quick"] in cmds
    ap = build_parser()
    (sub,) = [a for a in ap._actions if a.dest == "cmd"]
    for argv in cmds:
        argv = [a for a in argv if a != "..."]
        if not argv or "COMMAND" in argv or argv[-1] == "--help":
            continue
        if len(argv) == 1:  # a command named in the text
            assert argv[0] in sub.choices, argv
            continue
        ap.parse_args(argv)  # exits (fails the test) on an unknown command or option


def test_environment_table_names_real_arguments():
    """Every `name` in the 'action -> current' column of the Environments table is a keyword
    argument of that environment (or of the generic cell it passes its keywords to)."""
    import gymnasium as gym

    import battery_env  # noqa: F401
    from battery_env.envs import CellEnv

    cell_args = set(inspect.signature(CellEnv.__init__).parameters)
    rows = re.findall(
        r"^\| `(battery_env/[\w-]+)` \|[^|]*\|(.*)\|$", _section("Environments"), re.M
    )
    assert len(rows) >= 3
    for env_id, mapping in rows:
        cls = gym.registry[env_id].entry_point
        if isinstance(cls, str):
            mod, name = cls.split(":")
            cls = getattr(importlib.import_module(mod), name)
        args = set(inspect.signature(cls.__init__).parameters) | cell_args
        for name in re.findall(r"`(\w+)`", mapping):
            assert name in args, (env_id, name)


def test_headline_table_is_the_full_reproductions():
    """The README's paper table is `headline_table` of the committed full run (not retyped):
    paper numbers from governors.paper.paper_numbers, ours from results/paper/summary.json."""
    from governors.paper.report import headline_table

    summary = json.loads((ROOT / "results/paper/summary.json").read_text())
    assert summary["quick"] is False
    table = headline_table(summary)
    assert table in _section("The paper, reproduced"), "\n" + table


def test_governors_table_quotes_the_papers_table_i_as_typed_once():
    """The paper's Table I entries in the README's Governors section are governors.paper's."""
    from governors.paper import paper_numbers as PN
    from governors.paper.metrics import TABLE_I_COST
    from governors.paper.report import TABLE_I_SCENARIOS

    text = _section("Governors")
    assert TABLE_I_COST in " ".join(text.split())
    rows = re.findall(r"^\| 10 s (3C charging|7C discharging) \|(.*)\|$", text, re.M)
    assert [r[0] for r in rows] == ["3C charging", "7C discharging"]
    for (_, key), (_, cells) in zip(TABLE_I_SCENARIOS, rows, strict=True):
        *_, paper_mrg, paper_lmrg = (c.strip() for c in cells.split("|"))
        assert paper_mrg == f"{PN.TABLE_I[key]['MRG']:.2f}"
        assert paper_lmrg == f"{PN.TABLE_I[key]['LMRG']:.2f}"
    shares = " / ".join(f"{PN.TABLE_I[k]['LMRG_share_pct']:g} %" for _, k in TABLE_I_SCENARIOS)
    assert f"(paper: {shares})" in " ".join(text.split())
