"""The teaching notebooks: stored executed, run top to bottom, assert what their text says, store their figures.

Two kinds of test per notebook in ``notebooks/``:

* **as committed** (fast, no kernel): valid nbformat 4 on the ``python3`` kernel; a title; learning objectives
  and prerequisites at the top; the paper's equations cited by label (equ5, equ12, ...); a pointer to the shared
  notation table (``NOTATION.md``); a reference cell naming the paper; an "Exercises" section with 2-3 exercises
  and their solutions in code cells hidden by default (cell metadata ``"jupyter": {"source_hidden": true}``);
  at least one ``assert`` cell (each quantitative sentence of the text is followed by one); no pointer to files
  students do not have (the project's technical brief); and the outputs stored: every code cell executed, at
  least one stored PNG figure.
* **executed** (nbclient, ``python3`` kernel, a fresh temporary working directory, the *inline* matplotlib backend
  so figures become ``image/png`` outputs, one torch/BLAS thread): any cell error fails, including the notebook's
  own ``assert`` cells and its hidden solutions. The run must store at least one figure, and every figure drawn
  is inspected as it is rendered: each visible axes has labelled axes (on itself or on a panel sharing its row
  or column, a twin counting as the same panel; 3-D axes their z label too), and an axes with more than one line
  has a legend (on itself, a twin, the figure, or another panel of the figure: small multiples share one).
  A few printed numbers are checked here too, as a second guard beside the notebooks' own asserts.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("matplotlib_inline")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
CELL_TIMEOUT = 300
"""Seconds one cell may run before it counts as hung (a hang guard, not a speed check: the machines running the
suite differ up to 5x in speed)."""
NOTEBOOK_BUDGET = 120.0
"""Seconds a notebook may take on the project's 2-core machine (reported, not asserted: a timed assertion fails
on a slow or loaded machine without anything being wrong)."""
PAPER_TITLE = "Model predictive control-based value estimation for efficient reinforcement learning"

EXPECTED = sorted(p.name for p in NOTEBOOKS.glob("[0-9][0-9]_*.ipynb"))

FIGURE_CHECK = r'''
import json as _json

import matplotlib as _mpl
from matplotlib.backend_bases import FigureCanvasBase as _Canvas

_FIGURE_PROBLEMS, _FIGURES_SEEN = [], [0]
_print_figure = _Canvas.print_figure


def _same(a, b, i, j):
    pa, pb = a.get_position().bounds, b.get_position().bounds
    return abs(pa[i] - pb[i]) < 1e-6 and abs(pa[j] - pb[j]) < 1e-6


def _check_figure(fig):
    axes = [ax for ax in fig.axes if ax.get_visible() and getattr(ax, "_axis3don", ax.axison)
            and ax.get_label() != "<colorbar>"]  # 3-D axes keep their own switch, the 2-D frame is off
    title = next((ax.get_title() for ax in axes if ax.get_title()), "")
    for n, ax in enumerate(axes):
        where = f"figure {_FIGURES_SEEN[0]} ({title!r}) axes {n}"
        twins = [b for b in axes if _same(ax, b, 0, 1) and _same(ax, b, 2, 3)]
        column = [b for b in axes if _same(ax, b, 0, 2)]  # same x position and width
        row = [b for b in axes if _same(ax, b, 1, 3)]  # same y position and height
        if not any(b.get_xlabel() for b in twins + column):
            _FIGURE_PROBLEMS.append(f"{where}: no x label")
        if not any(b.get_ylabel() for b in twins + row):
            _FIGURE_PROBLEMS.append(f"{where}: no y label")
        if hasattr(ax, "get_zlabel") and not ax.get_zlabel():
            _FIGURE_PROBLEMS.append(f"{where}: no z label")
        if len(ax.lines) > 1 and not (any(b.get_legend() for b in axes) or fig.legends):
            _FIGURE_PROBLEMS.append(f"{where}: {len(ax.lines)} lines and no legend")


def _checked_print_figure(self, *args, **kwargs):
    _FIGURES_SEEN[0] += 1
    _check_figure(self.figure)
    return _print_figure(self, *args, **kwargs)


_Canvas.print_figure = _checked_print_figure
'''

FIGURE_REPORT = "print('FIGURE-REPORT ' + _json.dumps({'figures': _FIGURES_SEEN[0], 'problems': _FIGURE_PROBLEMS}))"


def _floats(pattern: str, text: str) -> list[float]:
    return [float(m) for m in re.findall(pattern, text)]


def _code(nb) -> list:
    return [c for c in nb.cells if c.cell_type == "code"]


def _png_count(nb) -> int:
    return sum("image/png" in out.get("data", {}) for c in _code(nb) for out in c.outputs)


def _check_01(text: str) -> None:
    # equ6 with P = DARE gives -K x0 for every horizon, equ5 does not at short horizons
    rows = re.findall(r"^\s*(\d+)\s+([-+]\d\.\d+)\s+(\S+)\s+([-+]\d\.\d+)\s+(\S+)$", text, re.M)
    assert len(rows) == 6, text
    assert all(float(r[2]) < 1e-9 for r in rows)
    assert float(rows[0][4]) > 0.1
    assert _floats(r"max deviation from the LQR trajectory = (\S+)", text)[0] < 1e-6


def _check_02(text: str) -> None:
    assert all(v < 1e-4 for v in _floats(r"max \|u_\w+ - u_daqp\| = (\S+)", text))
    assert text.count("bound=x_max step=1 component=0 violation=1.6500") == 3
    m = re.search(r"closed-loop cost: clipped LQR (\S+)\s+boxed MPC (\S+)", text)
    assert m and float(m[1]) > float(m[2]) + 1.0, text  # the example where clipping is not the MPC law


def _check_03(text: str) -> None:
    bellman = re.findall(r"argmax_grid Q\* = (\S+)\s+-Ks = (\S+)\s+max Q\* = (\S+)\s+V\*\(s\) = (\S+)", text)
    assert len(bellman) == 2
    for arg, ks, qmax, v in bellman:
        assert float(arg) == pytest.approx(float(ks), abs=1e-3) and float(qmax) == pytest.approx(float(v), abs=1e-5)
    m = re.search(r"discounted return over \d+ steps = (\S+)\s+V\*\(s0\) = (\S+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]), abs=1e-5)
    refined = _floats(r"largest \|a - u\| with 4 CEM iterations \+ 15 L-BFGS: (\S+)", text)
    assert len(refined) == 1 and refined[0] < 1e-6, text  # CEM + gradient refinement: equ6's action


def _check_04(text: str) -> None:
    m = re.search(r"max \|library - by hand\| over valid entries = (\S+)\s+masks equal: (\w+)", text)
    assert m and float(m[1]) < 1e-12 and m[2] == "True"
    m = re.search(r"equ11 library = (\S+)\s+by hand = (\S+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]))
    assert "gradient is finite (NaN entry masked): True" in text
    assert "N=1 targets: [5.5, 1.0]" in text


def _check_05(text: str) -> None:
    rows = {}
    for k, v in re.findall(r"^(Q-learning|Dyna-Q|Dyna-MPC N=3)\s+(-.*)$", text, re.M):  # the table's rows
        rows.setdefault(k, v)
    assert set(rows) == {"Q-learning", "Dyna-Q", "Dyna-MPC N=3"}
    comp = {k: [float(x) for x in v.split()[-2:]] for k, v in rows.items()}  # look-ups, Q writes per step
    assert comp["Q-learning"] == [0.0, 1.0] and comp["Dyna-Q"] == [20.0, 21.0]  # compute accounting
    lookups, writes = comp["Dyna-MPC N=3"]  # every rollout pair written: writes = look-ups + 1, up to 3 x 21
    assert 21.0 < writes <= 63.0 and writes - lookups == pytest.approx(1.0, abs=0.11)
    m = re.search(r"model_target = (\S+) over (\d+) reward terms;\s+by hand = (\S+) over (\d+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[3])) and m[2] == m[4]
    m = re.search(r"entries changed: (\d+) \(rollout pairs: (\d+)\);\s+max \|library - by hand\| = (\S+)", text)
    assert m and m[1] == m[2] and int(m[1]) > 1 and float(m[3]) < 1e-12


def _check_06(text: str) -> None:
    assert _floats(r"max \|obs - equ18 by hand\| = (\S+)", text)[0] < 1e-9
    m = re.search(r"reward (\S+)\s+equ20/equ21 by hand (\S+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]), abs=1e-9)


def _check_07(text: str) -> None:
    rows = {r[0]: tuple(int(v) for v in r[1:]) for r in re.findall(
        r"^(none N=2|invariant N=2|equality N=2)\s+feasible starts=\s*(\d+)\s+kept feasible=\s*(\d+)\s+"
        r"lost later=\s*(\d+)$", text, re.M)}
    assert set(rows) == {"none N=2", "invariant N=2", "equality N=2"}, text
    assert rows["none N=2"][2] > 0 and rows["invariant N=2"][2] == 0 and rows["equality N=2"][2] == 0
    assert rows["invariant N=2"][0] > rows["equality N=2"][0] > 0
    assert "InfeasibleError: bound=x_max step=2 component=0" in text
    m = re.search(r"plain = (\S+)\s+offset-free = (\S+)", text)
    assert m and float(m[1]) > 1e-2 and float(m[2]) < 1e-6


def _check_08(text: str) -> None:
    assert "all seeds >= 100: True" in text
    assert "medians equal the committed first_hold.csv: True" in text
    m = re.search(r"verdicts equal the committed summary.md: True \((\d+)/(\d+)\)", text)
    assert m and m[1] == m[2] and int(m[2]) >= 10
    assert "inconclusive" in text


def _check_09(text: str) -> None:
    m = re.search(r"long-pole truth: max \|A - A_true\| = (\S+)\s+max \|B - B_true\| = (\S+)", text)
    n = re.search(r"nominal model:\s+max \|A - A_nom\| = (\S+)\s+max \|B - B_nom\| = (\S+)", text)
    assert m and n, text
    assert float(m[1]) < 1e-2 and float(m[2]) < 1e-3
    assert float(m[1]) < 0.1 * float(n[1]) and float(m[2]) < 0.1 * float(n[2])
    assert "answer.md" in text


def _check_10(text: str) -> None:
    assert "printed C: argmin 1 on all 36 grid points: True" in text and "equ16: argmin 1 on all 36" in text
    assert _floats(r"finite difference\| = (\S+)", text)[0] < 1e-5
    assert _floats(r"bracket - \(1-g\)\(1 \+ e_m/e_pi\) = (\S+)", text)[0] >= 0
    assert text.count("(floor/ceil of N_c: True)") == 4


def _check_12(text: str) -> None:
    # the filter's first input is SLSQP's on the condensed problem; under the filter DDPG trains without a violation
    assert _floats(r"max \|u0_filter - u0_slsqp\| = (\S+)", text)[0] < 1e-5
    assert re.search(r"DDPG \+ filter +\d+ steps in .*: training violations +0,", text), text
    assert text.count("with    the filter: return") == 2 and all(
        v == 0 for v in _floats(r"with    the filter: return +\S+, violations +(\d+)", text))


CHECKS = {"01": _check_01, "02": _check_02, "03": _check_03, "04": _check_04, "05": _check_05, "06": _check_06,
          "07": _check_07, "08": _check_08, "09": _check_09, "10": _check_10, "12": _check_12}


def test_there_are_notebooks_and_a_notation_table():
    assert len(EXPECTED) >= 10
    assert (NOTEBOOKS / "NOTATION.md").is_file()
    readme = (NOTEBOOKS / "README.md").read_text()
    assert all(name in readme for name in EXPECTED), "every notebook is listed in notebooks/README.md"


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_as_committed(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    head = nb.cells[0].source
    assert "Learning objectives" in head and "Prerequisites" in head, f"{name}: objectives and prerequisites on top"
    prose = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert re.search(r"equ\d+", prose), f"{name}: cite the paper's equations by label (equ5, equ12, ...)"
    assert "NOTATION.md" in prose, f"{name}: point to the shared notation table"
    flat = re.sub(r"\s+", " ", prose.lower().replace("--", "-"))
    assert PAPER_TITLE.lower() in flat, f"{name}: a reference cell names the paper"
    every = "\n".join(c.source for c in nb.cells)
    assert not re.search(r"\bSPEC\b", every), f"{name}: no pointer to the project's brief (students lack it)"
    # exercises at the end, solutions hidden by default
    idx = next((i for i, c in enumerate(nb.cells) if c.cell_type == "markdown"
                and re.match(r"##\s+Exercises", c.source)), None)
    assert idx is not None, f"{name}: an '## Exercises' section"
    tail = nb.cells[idx:]
    exercises = [m for c in tail if c.cell_type == "markdown" for m in re.findall(r"^\*\*Exercise \d", c.source, re.M)]
    solutions = [c for c in tail if c.cell_type == "code" and c.metadata.get("jupyter", {}).get("source_hidden")]
    assert 2 <= len(exercises) <= 3 and len(solutions) >= len(exercises), f"{name}: 2-3 exercises, hidden solutions"
    assert any(re.search(r"^\s*assert\b", c.source, re.M) for c in _code(nb)[: len(_code(nb)) - len(solutions)]), \
        f"{name}: the lesson's claims are asserted"
    # stored executed, with figures
    assert all(c.execution_count is not None for c in _code(nb)), f"{name}: store it executed (nbconvert --execute)"
    assert not any(out.output_type == "error" for c in _code(nb) for out in c.outputs), f"{name}: stored an error"
    assert _png_count(nb) >= 1, f"{name}: at least one stored figure"


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_executes_top_to_bottom(name, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("PYTHONHASHSEED", "0")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    for c in _code(nb):
        c.outputs, c.execution_count = [], None
    nb.cells.insert(0, nbformat.v4.new_code_cell(FIGURE_CHECK))
    nb.cells.append(nbformat.v4.new_code_cell(FIGURE_REPORT))
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell (its own asserts included)
    elapsed = time.perf_counter() - t0
    text = "".join(
        out.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.output_type == "stream" and out.name == "stdout"
    )
    report = json.loads(re.search(r"^FIGURE-REPORT (.*)$", text, re.M)[1])
    assert report["figures"] >= 1 and _png_count(nb) >= 1, f"{name}: no figure stored"
    assert report["problems"] == [], f"{name}: {report['problems']}"
    if name[:2] in CHECKS:
        CHECKS[name[:2]](text)
    print(f"{name}: {elapsed:.1f} s (budget {NOTEBOOK_BUDGET} s), {report['figures']} figure(s)")  # -s / -rA
