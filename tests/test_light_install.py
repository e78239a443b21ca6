"""The library alone installs light: ``pip install mpc-bridge`` gives ``linear_mpc`` and ``mpc_bridge`` without torch.

One test builds the project's wheel from a copy of its sources, installs it with its core dependencies only (no
extras) into a fresh virtual environment, and there imports every module of ``mpc_bridge`` and ``linear_mpc`` and
solves an MPC problem on every backend against the closed form of SPEC 3 (no constraints, ``P = DARE``: the first
input is ``-K x0`` with ``K`` from ``control.dlqr``), asserting that torch, tqdm, Ray and MuJoCo are not installed.
The venv is made without pip (``venv --without-pip``): this interpreter's pip installs into it (``pip --python``),
from pip's cache and the configured indexes, with ``--no-compile``; 18-37 s measured on the shared
2-core machine (load 6-8).

A fast test imports every module of both packages in this (full) venv and checks that torch, tqdm, Ray, MuJoCo,
``learned_mpc`` and ``studies`` stay unloaded. Another checks the SPEC 10 fact that ``rliable`` imports
(rliable 1.2 pins ``arch<8``; ``arch`` 7.2 fails to import under pandas 3, so the ``rl`` extra pins ``pandas<3``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("mpc_bridge", "linear_mpc", "learned_mpc", "studies")

LIGHT_SCRIPT = textwrap.dedent(
    """
    import importlib, importlib.util, pkgutil, sys

    heavy = ("torch", "tqdm", "ray", "mujoco", "rliable", "pysindy")
    found = [name for name in heavy if importlib.util.find_spec(name) is not None]
    assert not found, f"installed without extras, yet present: {found}"

    import mpc_bridge, linear_mpc
    for pkg in (mpc_bridge, linear_mpc):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            importlib.import_module(info.name)

    import control
    import gymnasium as gym
    import numpy as np

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    G, E = np.diag([1.0, 0.1]), np.array([[0.01]])
    K, _, _ = control.dlqr(A, B, G, E)
    x0 = np.array([1.0, -0.5])
    for solver in ("osqp", "daqp", "casadi"):
        mpc = linear_mpc.LinearMPC((A, B), G, E, 8, "dare", solver=solver)
        err = float(np.max(np.abs(mpc.control(x0) + K @ x0)))
        assert err < 1e-4, (solver, err)
        bounded = linear_mpc.LinearMPC((A, B), G, E, 8, "dare", u_min=-0.5, u_max=0.5, solver=solver)
        u = bounded.solve(x0).u
        assert np.all(u >= -0.5 - 1e-6) and np.all(u <= 0.5 + 1e-6) and abs(u[0, 0] + 0.5) < 1e-4, (solver, u[0])
    env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E)
    obs, _ = env.reset(seed=0)
    nxt, r, *_ = env.step(np.array([0.1]))
    assert np.allclose(nxt, A @ obs + B @ [0.1]), (nxt, obs)
    assert "torch" not in sys.modules
    print("LIGHT-OK")
    """
)


def _copy_sources(dst: Path) -> Path:
    src = dst / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return src


def test_core_dependencies_leave_out_the_learned_layer():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {d.split(">")[0].split("<")[0].split("=")[0].split("[")[0].strip().lower() for d in meta["dependencies"]}
    assert not core & {"torch", "tqdm", "ray", "mujoco", "rliable", "pysindy", "pandas"}, core
    rl = " ".join(meta["optional-dependencies"]["rl"])
    for req in ("torch>=2.3", "tqdm", "rliable>=1.2", "pandas<3", "pysindy"):
        assert req in rl, (req, rl)


def test_fresh_venv_without_extras_solves_mpc_and_has_no_torch(tmp_path):
    src = _copy_sources(tmp_path)
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    # the project's own wheel, built with this venv's setuptools (no isolated build env to install)
    subprocess.run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(src)],
                   check=True, capture_output=True, text=True)
    (wheel,) = wheels.glob("mpc_bridge-*.whl")
    venv = tmp_path / "light"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    inst = subprocess.run([*pip, "--python", str(py), "install", "-q", "--no-compile", str(wheel)],
                          capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout + inst.stderr
    run = subprocess.run([str(py), "-c", LIGHT_SCRIPT], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 0 and "LIGHT-OK" in run.stdout, run.stdout + run.stderr


def test_library_modules_do_not_load_torch_even_where_it_is_installed():
    # every module of mpc_bridge and linear_mpc, imported in a fresh interpreter of this (full) venv
    code = textwrap.dedent(
        """
        import importlib, pkgutil, sys
        import mpc_bridge, linear_mpc
        for pkg in (mpc_bridge, linear_mpc):
            for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
                importlib.import_module(info.name)
        print(sorted(m for m in ("torch", "tqdm", "ray", "mujoco", "learned_mpc", "studies") if m in sys.modules))
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]", run.stdout


def test_rliable_imports_with_the_pinned_pandas():
    pandas = pytest.importorskip("pandas")
    assert int(pandas.__version__.split(".")[0]) < 3, pandas.__version__
    import numpy as np
    from rliable import library as rly
    from rliable import metrics

    scores = {"a": np.linspace(0.0, 1.0, 8).reshape(8, 1)}
    point, _ = rly.get_interval_estimates(scores, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=50)
    # IQM of 8 evenly spaced scores: the mean of the middle four, (2 + 3 + 4 + 5) / 7 / 4 = 0.5
    assert point["a"][0] == pytest.approx(0.5)
