"""Every code block of README.md runs as written, on presets shrunk to tiny networks and short
runs (the README's own arguments, e.g. ``--steps``, still apply on top).

Python blocks run in this process, one namespace for the file, in a temporary directory; a block
that calls ``use_cpu_devices`` must run before JAX's first computation, so it runs in a fresh
process. In bash blocks every ``dmlac-jax`` command runs through ``dmlac_jax.cli.main``; the
setup commands and the test command itself are the only other commands allowed."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
import textwrap

import jax
import pytest

from dmlac_jax.cli import main
from dmlac_jax.config import PRESETS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, "README.md")
SHORT = dict(policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=16,
             updates_per_step=1, learning_starts=20, replay_capacity=1_000, total_steps=60, chunk_size=20,
             model_hidden=(16,), ensemble_size=2, horizon=2)
SHORT_EVALUATION = dict(eval_every=30, eval_episodes=1)  # for the presets that evaluate
# Commands of the bash blocks that set up a machine, or are this test suite itself.
NOT_RUN_HERE = ("python3 -m venv ", ". .venv/bin/activate", "pip install ", "python -m pytest tests")

jax.devices()  # the in-process blocks meet a started JAX, as a user's session after its first computation


def fenced_blocks() -> list[tuple[str, str]]:
    """``(language, code)`` of every fenced block of the README, in order."""
    found, language, lines = [], None, []
    with open(README) as f:
        for line in f:
            if line.startswith("```"):
                if language is None:
                    language, lines = line[3:].strip(), []
                else:
                    found.append((language, "".join(lines)))
                    language = None
            elif language is not None:
                lines.append(line)
    assert language is None, "README.md has an unclosed code block"
    return found


def blocks(language: str) -> list[str]:
    return [code for lang, code in fenced_blocks() if lang == language]


@pytest.fixture
def short_presets(monkeypatch, tmp_path):
    for name, fields in list(PRESETS.items()):
        monkeypatch.setitem(PRESETS, name, {**fields, **SHORT, **(SHORT_EVALUATION if "eval_every" in fields else {})})
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_readme_has_the_blocks_this_test_runs():
    assert len(blocks("python")) >= 3 and len(blocks("bash")) >= 2
    assert {lang for lang, _ in fenced_blocks()} == {"python", "bash"}  # nothing this test would skip


@pytest.mark.slow
def test_python_blocks_run(short_presets):
    namespace: dict = {}
    for i, code in enumerate(blocks("python")):
        if "use_cpu_devices" in code:
            _run_in_fresh_process(code, short_presets)
            continue
        exec(compile(code, f"README.md python block {i}", "exec"), namespace)
    result = namespace["result"]
    assert result.config.eval_every == 1000 and result.rewards.shape == (5, SHORT["total_steps"])
    assert namespace["phase2"].config.reacher_target == (-0.159, 0.069)
    assert os.listdir(short_presets / "runs" / "tb" / "seed-4") and os.path.isfile(short_presets / "runs" / "videos" / "seed-4.mp4")
    points = namespace["points"]
    assert [r.config.policy_lr for r in points] == [1e-4, 3e-4, 1e-3]
    assert all(r.rewards.shape == (2, 2_000) and r.evaluations["returns"].shape[0] == 2 for r in points)


@pytest.mark.slow
def test_bash_blocks_run(short_presets, capsys):
    commands = [c.strip() for code in blocks("bash") for line in code.splitlines()
                if line.strip() and not line.strip().startswith("#") for c in line.split("&&")]
    ran = 0
    for command in commands:
        if command.startswith(NOT_RUN_HERE):
            continue
        argv = shlex.split(command)
        assert argv[0] == "dmlac-jax", f"README command {command!r} is neither dmlac-jax nor a setup step"
        assert main(argv[1:]) == 0, f"README command failed: {command}"
        ran += 1
    out = capsys.readouterr().out
    assert ran >= 6 and "final cumulative reward per seed" in out
    assert os.path.isfile(short_presets / "runs" / "quickstart" / "cumulative_reward.png")
    assert os.path.isfile(short_presets / "pendulum.png")
    assert os.path.isfile(short_presets / "runs" / "pendulum-v1-seed1.mp4")
    assert os.listdir(short_presets / "runs" / "tb" / "seed-1")
    sweep = short_presets / "runs" / "sac-sweep"
    assert len((sweep / "sweep.csv").read_text().splitlines()) == 1 + 6 and os.path.isfile(sweep / "sweep.png")
    assert os.path.isfile(sweep / "policy_lr=0.001,tau=0.02" / "summary.json")


def _run_in_fresh_process(code: str, cwd) -> None:
    prelude = textwrap.dedent(f"""
        from dmlac_jax.config import PRESETS
        for name in PRESETS:
            PRESETS[name] = {{**PRESETS[name], **{SHORT!r}}}
    """)
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    postlude = "\nassert result.devices == dmlac_jax.cpu_devices_for(5) > 1, result.devices\n"
    done = subprocess.run([sys.executable, "-c", prelude + code + postlude], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
