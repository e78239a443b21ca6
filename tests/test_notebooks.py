"""The teaching notebooks execute top to bottom, are stored without outputs, and print what they teach.

Each notebook in ``notebooks/`` is run with nbclient on the ``python3`` kernel in a fresh temporary working
directory, with ``MPLBACKEND=Agg`` and one torch thread, and fails on any cell error. Besides "runs without
error", each notebook's printed numbers are checked against the fact it teaches (LQR = MPC with the DARE
terminal weight, backends agree, equ8 = equ6 on the LQ problem, equ12 by hand = library, ...), so a notebook
that silently stops showing its point fails too.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
CELL_TIMEOUT = 300
"""Seconds one cell may run before it counts as hung (a hang guard, not a speed check: the machines running the
suite differ up to 5x in speed)."""
NOTEBOOK_BUDGET = 20.0
"""Seconds a notebook should take on an idle 2-core machine of the project's fast kind (reported, not asserted:
a timed assertion fails on a slow or loaded machine without anything being wrong)."""

EXPECTED = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))


def _floats(pattern: str, text: str) -> list[float]:
    return [float(m) for m in re.findall(pattern, text)]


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


def _check_03(text: str) -> None:
    # Bellman: max_a Q*(s, a) = V*(s) and the grid argmax is -Ks; the env's discounted return of -Ks is V*(s0)
    bellman = re.findall(r"argmax_grid Q\* = (\S+)\s+-Ks = (\S+)\s+max Q\* = (\S+)\s+V\*\(s\) = (\S+)", text)
    assert len(bellman) == 2
    for arg, ks, qmax, v in bellman:
        assert float(arg) == pytest.approx(float(ks), abs=1e-3) and float(qmax) == pytest.approx(float(v), abs=1e-5)
    m = re.search(r"discounted return over \d+ steps = (\S+)\s+V\*\(s0\) = (\S+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]), abs=1e-5)
    # equ8 on the true model picks equ6's first action, to the planner's tolerance
    errs = _floats(r"\|a - u\|=(\S+)", text)
    assert len(errs) == 4 and max(errs) < 1e-3, text


def _check_04(text: str) -> None:
    m = re.search(r"max \|library - by hand\| over valid entries = (\S+)\s+masks equal: (\w+)", text)
    assert m and float(m[1]) < 1e-12 and m[2] == "True"
    m = re.search(r"equ11 library = (\S+)\s+by hand = (\S+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]))
    assert "gradient is finite (NaN entry masked): True" in text
    assert "N=1 targets: [5.5, 1.0]" in text


def _check_05(text: str) -> None:
    rows = dict(re.findall(r"^(Q-learning|Dyna-Q|Dyna-MPC N=3)\s+(.*)$", text, re.M))
    assert set(rows) == {"Q-learning", "Dyna-Q", "Dyna-MPC N=3"}
    comp = {k: [float(x) for x in v.split()[-2:]] for k, v in rows.items()}  # look-ups, Q writes per step
    assert comp["Q-learning"] == [0.0, 1.0] and comp["Dyna-Q"] == [20.0, 21.0]  # compute accounting
    lookups, writes = comp["Dyna-MPC N=3"]  # every rollout pair written: writes = look-ups + 1, up to 3 x 21
    assert 21.0 < writes <= 63.0 and writes - lookups == pytest.approx(1.0, abs=0.11)
    assert float(rows["Dyna-MPC N=3"].split()[1]) == -13.0  # every seed greedy-optimal after 120 episodes
    m = re.search(r"model_target = (\S+) over (\d+) reward terms;\s+by hand = (\S+) over (\d+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[3])) and m[2] == m[4]
    m = re.search(r"library (\[.*\])\s+by hand (\[.*\])", text)
    assert m and m[1] == m[2]
    m = re.search(r"entries changed: (\d+) \(rollout pairs: (\d+)\);\s+max \|library - by hand\| = (\S+)", text)
    assert m and m[1] == m[2] and float(m[3]) < 1e-12


def _check_06(text: str) -> None:
    assert _floats(r"max \|obs - equ18 by hand\| = (\S+)", text)[0] < 1e-9
    m = re.search(r"reward (\S+)\s+equ20/equ21 by hand (\S+)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]), abs=1e-9)
    for label in (r"constant action 0 \(ifds\)", r"keep-out LinearMPC \(velocity\)"):  # both fly the test obstacle
        assert re.search(label + r"\s+success=True\s+steps=\d+\s+return=\S+\s+collisions=0", text), label


def _check_07(text: str) -> None:
    # a short horizon loses feasibility without a terminal set; with the invariant set (or x_N = 0) it never does
    rows = {r[0]: tuple(int(v) for v in r[1:]) for r in re.findall(
        r"^(none N=2|invariant N=2|equality N=2)\s+feasible starts=\s*(\d+)\s+kept feasible=\s*(\d+)\s+"
        r"lost later=\s*(\d+)$", text, re.M)}
    assert set(rows) == {"none N=2", "invariant N=2", "equality N=2"}, text
    assert rows["none N=2"][2] > 0 and rows["invariant N=2"][2] == 0 and rows["equality N=2"][2] == 0
    assert rows["invariant N=2"][0] > rows["equality N=2"][0] > 0
    assert "InfeasibleError: bound=x_max step=2 component=0" in text
    m = re.search(r"the invariant-set controller refuses (\d+) of the (\d+) starts the plain one loses", text)
    assert m and m[1] == m[2] == str(rows["none N=2"][2])
    assert _floats(r"max of H x_N - h over every invariant-set plan = (\S+)", text)[0] <= 1e-8
    # offset-free tracking under mismatch: no offset where the plain MPC keeps one
    m = re.search(r"plain = (\S+)\s+offset-free = (\S+)", text)
    assert m and float(m[1]) > 1e-2 and float(m[2]) < 1e-6
    m = re.search(r"offset-free final input = (\S+)\s+\(the plant's equilibrium input -w = (\S+)\)", text)
    assert m and float(m[1]) == pytest.approx(float(m[2]), abs=1e-6)


def _check_08(text: str) -> None:
    assert "all seeds >= 100: True" in text
    assert "medians equal the committed first_hold.csv: True" in text
    m = re.search(r"verdicts equal the committed summary.md: True \((\d+)/(\d+)\)", text)
    assert m and m[1] == m[2] and int(m[2]) >= 3


def _check_09(text: str) -> None:
    # least squares on the mismatched env's transitions finds the long-pole plant, not the nominal model
    m = re.search(r"long-pole truth: max \|A - A_true\| = (\S+)\s+max \|B - B_true\| = (\S+)", text)
    n = re.search(r"nominal model:\s+max \|A - A_nom\| = (\S+)\s+max \|B - B_nom\| = (\S+)", text)
    assert m and n, text
    assert float(m[1]) < 1e-2 and float(m[2]) < 1e-3
    assert float(m[1]) < 0.1 * float(n[1]) and float(m[2]) < 0.1 * float(n[2])
    ret = dict(re.findall(r"^(true-model LinearMPC|LS-identified LinearMPC).*?return=(\S+)", text, re.M))
    assert float(ret["true-model LinearMPC"]) < 200.0 and float(ret["LS-identified LinearMPC"]) == 500.0
    m = re.search(r"^(\d+) rows of CartPole-v1 in the committed quick results", text, re.M)
    assert m and int(m[1]) > 0


def _check_10(text: str) -> None:
    # the printed bound (and equ16) is increasing: argmin 1 everywhere; the derivative's closed form and lower bound
    assert "printed C: argmin 1 on all 36 grid points: True" in text and "equ16: argmin 1 on all 36" in text
    assert _floats(r"finite difference\| = (\S+)", text)[0] < 1e-5
    assert _floats(r"bracket - \(1-g\)\(1 \+ e_m/e_pi\) = (\S+)", text)[0] >= 0
    assert text.count("(floor/ceil of N_c: True)") == 4


CHECKS = {"01": _check_01, "02": _check_02, "03": _check_03, "04": _check_04, "05": _check_05, "06": _check_06,
          "07": _check_07, "08": _check_08, "09": _check_09, "10": _check_10}


def test_there_are_notebooks_and_each_has_a_check():
    assert len(EXPECTED) >= 4
    assert all(name[:2] in CHECKS for name in EXPECTED)


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_is_saved_without_outputs(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    prose = "".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert re.search(r"equ\d+", prose), f"{name}: cite the paper's equations by label (equ5, equ12, ...)"
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{name}: clear outputs before committing"


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_executes_top_to_bottom(name, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("PYTHONHASHSEED", "0")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - t0
    text = "".join(
        out.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.output_type == "stream" and out.name == "stdout"
    )
    CHECKS[name[:2]](text)
    print(f"{name}: {elapsed:.1f} s (budget {NOTEBOOK_BUDGET} s)")  # shown with -s / -rA
