"""The documentation: every Python block of the user guide runs, and the generated pages carry their sources.

The site itself is built by ``make docs`` (warnings are errors); these tests need no Sphinx.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
GUIDE_PAGES = sorted([DOCS / "getting_started.md", *(DOCS / "guide").glob("*.md")])
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
#: CPU seconds one block may take (the target is under 2 s; twice that fails)
BLOCK_CPU_LIMIT = 4.0
#: imported before the blocks are timed: a block's time is its own work, not a first import of the stack
#: (torch._dynamo is what torch.optim imports on its first step: 2.8 CPU s here)
HEAVY_IMPORTS = ("torch", "torch._dynamo", "casadi", "control", "gymnasium", "pandas", "linear_mpc",
                 "mpc_bridge.envs", "learned_mpc.planner", "learned_mpc.tabular", "studies.runner")


def python_blocks(page: Path) -> list[tuple[int, str]]:
    """The ```python blocks of a Markdown page, with the line each starts on."""
    text = page.read_text(encoding="utf-8")
    return [(text[: m.start()].count("\n") + 2, m.group(1)) for m in BLOCK.finditer(text)]


def _load_generator():
    spec = importlib.util.spec_from_file_location("generated_pages", DOCS / "_ext" / "generated_pages.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("page", GUIDE_PAGES, ids=lambda p: p.relative_to(DOCS).as_posix())
def test_guide_blocks_run(page: Path) -> None:
    """Each page's blocks run in order in one namespace, each within the CPU limit."""
    for name in HEAVY_IMPORTS:
        importlib.import_module(name)
    blocks = python_blocks(page)
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    for line, source in blocks:
        start = time.process_time()
        exec(compile(source, f"{page.relative_to(ROOT)}:{line}", "exec"), namespace)  # noqa: S102
        spent = time.process_time() - start
        assert spent < BLOCK_CPU_LIMIT, f"{page.name} block at line {line} took {spent:.1f} CPU s"


def test_every_guide_page_has_code_or_is_prose() -> None:
    """The task pages with an API show it in runnable code (the readings page is prose)."""
    for name in ("classical_mpc", "mpc_rl", "own_plant", "studies"):
        assert python_blocks(DOCS / "guide" / f"{name}.md"), f"docs/guide/{name}.md has no python block"


def test_study_pages_carry_summary_and_figures() -> None:
    """A study's page holds its committed summary's table rows and every figure of its folder."""
    gen = _load_generator()
    folders = gen.study_folders()
    names = {f.name for f in folders}
    assert {"paper-cartpole", "classical-vs-learned", "horizon-bound"} <= names
    assert "runs" not in names
    folder = gen.RESULTS / "paper-cartpole"
    page = gen.study_page(folder, names)
    summary = (folder / "summary.md").read_text(encoding="utf-8")
    first_row = next(line for line in summary.splitlines() if line.startswith("| CartPole"))
    assert first_row in page
    for png in folder.glob("*.png"):
        assert f"(paper-cartpole/{png.name})" in page
    assert page.count("\n# ") == 0 and page.startswith("# paper-cartpole\n")


def test_relink_and_headings() -> None:
    """Relative links become repository paths or sibling pages; headings move under the page's."""
    gen = _load_generator()
    folder = gen.RESULTS / "paper-humanoid"
    text = "see [runs](runs.csv), [the cut](../paper-humanoid-2core), [web](https://x.org) and ![f](a.png)"
    out = gen._relink(text, folder, {"paper-humanoid-2core"})
    assert "runs (`results/paper-humanoid/runs.csv`)" in out
    assert "[the cut](paper-humanoid-2core.md)" in out
    assert "[web](https://x.org)" in out
    assert "![f](paper-humanoid/a.png)" in out
    shifted = gen._shift_headings("# title\n## a\n```\n# not a heading\n```\n### b\n", 1, True)
    assert shifted == "### a\n```\n# not a heading\n```\n#### b\n"


def test_readme_is_a_front_page() -> None:
    """README stays a front page (at most 150 lines) whose relative links all exist, pointing into the docs."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 150
    targets = [t for t in re.findall(r"\]\(([^)\s]+)\)", text) if not re.match(r"^[a-z]+:", t)]
    missing = [t for t in targets if not (ROOT / t.split("#")[0]).exists()]
    assert not missing, f"README links to missing files: {missing}"
    readings = {Path(t).stem for t in targets if t.startswith("docs/results/readings/")}
    assert readings and all((ROOT / "results" / name).is_dir() for name in readings)
    assert "docs/guide/classical_mpc.md" in targets and "docs/getting_started.md" in targets
