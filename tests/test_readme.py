"""Every ```python block of README.md runs, so the README cannot drift from the code.

How a snippet runs (the README says so too):

* the README reads top to bottom: a snippet may use what an earlier one imported (:func:`earlier_imports`);
* its other free names come from :func:`snippet_namespace`: ``env`` is block reaching with 64x64 heightmaps (the
  CPU preset's; NatureCNN needs at least 36) and 4-step episodes, ``teacher`` and ``t`` its planner;
* its step counts are shrunk by :func:`shrink`: ``learn(N, ...)`` becomes ``learn(README_STEPS, ...)`` and
  ``n_demo_episodes=N`` becomes ``n_demo_episodes=2``. ``README_STEPS`` (environment variable
  ``SB3_SYMVD_README_STEPS``, default 1): SymVDSAC learns from its first step (``learning_starts=0``, the
  demonstrations are stored first), so one step already runs the whole update, at the snippet's network size.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from sb3_symvd.envs import make_env
from sb3_symvd.teachers import PlannerTeacher

README = Path(__file__).resolve().parents[1] / "README.md"
README_STEPS = int(os.environ.get("SB3_SYMVD_README_STEPS", "1"))
README_DEMO_EPISODES = 2


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(line number, code) of every fenced ```python block of ``text``."""
    return [
        (text[: match.start(1)].count("\n") + 1, match.group(1))
        for match in re.finditer(r"^```python\n(.*?)^```", text, flags=re.S | re.M)
    ]


def earlier_imports(blocks: list[tuple[int, str]], index: int) -> str:
    """The top-level import lines of the blocks before ``blocks[index]``."""
    lines = (line for _, code in blocks[:index] for line in code.splitlines())
    return "".join(f"{line}\n" for line in lines if line.startswith(("import ", "from ")))


def shrink(code: str) -> str:
    """``code`` with :data:`README_STEPS` env steps per ``learn`` and :data:`README_DEMO_EPISODES` demonstrations."""
    code = re.sub(r"\.learn\(\s*[\d_]+", f".learn({README_STEPS}", code)
    return re.sub(r"n_demo_episodes=[\d_]+", f"n_demo_episodes={README_DEMO_EPISODES}", code)


def snippet_namespace() -> dict:
    """The names the README's snippets use without defining them."""
    teacher = PlannerTeacher()
    return {"env": make_env("BlockReaching", obs_size=64, max_episode_steps=4), "teacher": teacher, "t": teacher}


BLOCKS = python_blocks(README.read_text())


def test_the_readme_has_python_snippets_and_they_are_shrunk():
    assert len(BLOCKS) >= 3
    code = "\n".join(code for _, code in BLOCKS)
    assert ".learn(" in code
    shrunk = shrink(code)
    assert re.findall(r"\.learn\(([\d_]+)", shrunk) == [str(README_STEPS)] * code.count(".learn(")
    assert "n_demo_episodes=100" not in shrunk


@pytest.mark.parametrize("index", range(len(BLOCKS)), ids=[f"README.md:{line}" for line, _ in BLOCKS])
def test_readme_snippet_runs(index):
    line, code = BLOCKS[index]
    namespace = snippet_namespace()
    exec(earlier_imports(BLOCKS, index), namespace)
    try:
        exec(compile(shrink(code), f"README.md:{line}", "exec"), namespace)
    finally:
        namespace["env"].close()
