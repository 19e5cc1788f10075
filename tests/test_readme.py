"""Every ```python block of README.md and of docs/**/*.md runs, so neither can drift from the code.

How a snippet runs (the docs' getting-started page says so too):

* a page reads top to bottom: a snippet may use what an earlier one of the same page imported
  (:func:`earlier_imports`);
* its other free names come from :func:`snippet_namespace`: ``env`` is block reaching with 64x64 heightmaps (the
  CPU preset's; NatureCNN needs at least 36) and 4-step episodes, ``teacher`` and ``t`` its planner;
* its step counts are shrunk by :func:`shrink`: ``learn(N, ...)`` becomes ``learn(README_STEPS, ...)`` and
  ``n_demo_episodes=N`` becomes ``n_demo_episodes=2``. ``README_STEPS`` (environment variable
  ``SB3_SYMVD_README_STEPS``, default 1): SymVDSAC learns from its first step (``learning_starts=0``, the
  demonstrations are stored first), so one step already runs the whole update, at the snippet's network size;
* it runs in a fresh temporary folder (a snippet that saves a model writes there); the README's first snippet,
  its self-contained example, runs with no name given at all.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from sb3_symvd.envs import make_env
from sb3_symvd.teachers import PlannerTeacher

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The pages whose snippets run: the README, then every docs page (build outputs excluded).
PAGES = [README, *sorted(p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts)]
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
    """The names the snippets use without defining them."""
    teacher = PlannerTeacher()
    return {"env": make_env("BlockReaching", obs_size=64, max_episode_steps=4), "teacher": teacher, "t": teacher}


def page_name(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


BLOCKS = {page_name(page): python_blocks(page.read_text()) for page in PAGES}
CASES = [(name, index) for name, blocks in BLOCKS.items() for index in range(len(blocks))]


def test_the_pages_have_python_snippets_and_they_are_shrunk():
    assert len(BLOCKS["README.md"]) >= 1 and len(CASES) >= 8
    assert "docs/getting_started.md" in BLOCKS and BLOCKS["docs/getting_started.md"]
    code = "\n".join(code for blocks in BLOCKS.values() for _, code in blocks)
    assert ".learn(" in code
    shrunk = shrink(code)
    assert re.findall(r"\.learn\(([\d_]+)", shrunk) == [str(README_STEPS)] * code.count(".learn(")
    assert "n_demo_episodes=100" not in shrunk


@pytest.mark.parametrize(("page", "index"), CASES, ids=[f"{p}:{BLOCKS[p][i][0]}" for p, i in CASES])
def test_snippet_runs(page, index, tmp_path, monkeypatch):
    blocks = BLOCKS[page]
    line, code = blocks[index]
    monkeypatch.chdir(tmp_path)
    # the README's example is self-contained: it runs with no name given, as a user would paste it
    namespace = {} if (page, index) == ("README.md", 0) else snippet_namespace()
    given_env = namespace.get("env")
    exec(earlier_imports(blocks, index), namespace)
    try:
        exec(compile(shrink(code), f"{page}:{line}", "exec"), namespace)
    finally:
        for env in {id(e): e for e in (given_env, namespace.get("env")) if e is not None}.values():
            env.close()
