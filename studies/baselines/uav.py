"""Classical baseline for the UAV task (velocity mode): linear MPC with keep-out half-planes.

The UAV is modelled as a point mass that moves with the commanded velocity, ``p_{k+1} = p_k + dt u_k``
(``u`` in m/s), a linear model solved by :class:`linear_mpc.LinearMPC` with the cost
``sum_k (p_k - p_e)'G(p_k - p_e) + u_k'E u_k + du_k' R_d du_k + (p_N - p_e)'P(p_N - p_e)``.
At every control step and for every predicted stage ``k = 1..N`` the obstacle's predicted centre ``o_k`` gives
one keep-out half-plane tangent to the (inflated) obstacle circle, linearised about the previous plan's
predicted position ``pbar_k`` (shifted by one step): ``n_k'(p_k - o_k) >= R + margin`` with ``n_k`` the
horizontal unit vector from ``o_k`` to ``pbar_k``. Every point of the half-plane is outside the circle, so
the constraint is conservative; the rows are soft (exact L1 penalty) so the QP stays feasible when the
obstacle closes in. Horizontal speed is bounded by an inscribed octagon of the ``v_max`` disc (hard input
rows would be as good; they are soft with the same large penalty), vertical speed by a box.

The obstacle path comes from the scenario (``predictor="scenario"``, the env's known obstacle motion via
:func:`mpc_bridge.envs.uav.obstacle_state`; pass the env) or from the observation alone
(``predictor="constant_velocity"``: the observed centre and velocity extrapolated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from linear_mpc import LinearMPC, MPCError
from linear_mpc.safety import keepout_halfspaces
from mpc_bridge.checks import check_choice, check_positive, reject_unknown
from mpc_bridge.envs.uav import UAVConfig, obstacle_state, positions_from_obs

__all__ = [
    "UAVMPCSettings",
    "UAVKeepOutMPC",
    "ConstantAction",
    "RandomAction",
    "evaluate_uav_baseline",
    "constant_action_success",
    "AffineMPC",
    "keepout_controller",
    "identified_keepout_controller",
    "path_metrics",
]

PREDICTORS = ("scenario", "constant_velocity")


@dataclass(frozen=True)
class UAVMPCSettings:
    """Settings of :class:`UAVKeepOutMPC` (validated on construction)."""

    horizon: int = 15
    """Prediction horizon ``N`` (steps)."""
    position_weight: float = 1.0
    """Stage weight ``G = g I`` on the distance to the goal."""
    terminal_weight: float = 10.0
    """Terminal weight ``P = p I``."""
    input_weight: float = 0.1
    """Input weight ``E = e I`` on the commanded velocity."""
    rate_weight: float = 5.0
    """Input-rate weight ``R_d = r I`` on velocity changes (smooth turns suit the yaw-rate limit)."""
    margin: float = 0.05
    """Extra clearance (m) added to ``R = rho_o + rho_u`` in the keep-out rows."""
    speed_fraction: float = 0.95
    """Fraction of ``v_max`` the planned speed may use (the octagon's vertices lie on this circle)."""
    predictor: str = "scenario"
    """Obstacle path: ``"scenario"`` (known motion, needs the env) or ``"constant_velocity"`` (from obs)."""
    solver: str = "osqp"
    """LinearMPC backend: ``"osqp"``, ``"daqp"`` or ``"casadi"``."""
    slack_weight: float = 1e4
    """L1 weight of the keep-out slacks (the L2 weight is a tenth of it)."""

    def __post_init__(self) -> None:
        check_positive("horizon", self.horizon, integer=True)
        for name in ("position_weight", "terminal_weight", "input_weight", "slack_weight"):
            check_positive(name, getattr(self, name))
        for name in ("rate_weight", "margin"):
            check_positive(name, getattr(self, name), strict=False)
        check_positive("speed_fraction", self.speed_fraction)
        if self.speed_fraction > 1:
            raise ValueError(f"speed_fraction must be in (0, 1], got {self.speed_fraction}")
        check_choice("predictor", self.predictor, PREDICTORS)
        check_choice("solver", self.solver, ("osqp", "daqp", "casadi"))


class UAVKeepOutMPC:
    """Linear MPC for ``mpc_bridge/UAVObstacle-v0`` in ``action_mode="velocity"`` (a ``Controller``).

    Parameters
    ----------
    config : UAVConfig, optional
        The env's configuration (``env.unwrapped.config``); taken from ``env`` when that is given.
    env : gymnasium.Env, optional
        The env being controlled; needed by ``predictor="scenario"``, which reads the episode's scenario and
        time (``env.unwrapped.scenario``, ``env.unwrapped.time``) to predict the obstacle path.
    settings : UAVMPCSettings, optional
        Weights, horizon, margin, predictor, solver.
    **kwargs
        Fields of :class:`UAVMPCSettings` as keywords (instead of ``settings``); unknown names raise ``TypeError``.
    """

    def __init__(
        self,
        config: UAVConfig | None = None,
        env: gym.Env | None = None,
        settings: UAVMPCSettings | None = None,
        **kwargs: Any,
    ) -> None:
        reject_unknown("UAVKeepOutMPC", kwargs, UAVMPCSettings.__dataclass_fields__)
        if settings is not None and kwargs:
            raise ValueError("give settings or keyword settings, not both")
        self.settings = settings if settings is not None else UAVMPCSettings(**kwargs)
        if env is not None:
            config = env.unwrapped.config
        if config is None:
            raise ValueError("config (or env) must be given")
        if not isinstance(config, UAVConfig):
            raise ValueError(f"config must be a UAVConfig, got {type(config).__name__}")
        if config.action_mode != "velocity":
            raise ValueError(f"UAVKeepOutMPC needs action_mode='velocity', got {config.action_mode!r}")
        if self.settings.predictor == "scenario" and env is None:
            raise ValueError("predictor='scenario' needs env (to read the episode's obstacle motion)")
        self.config, self.env = config, env
        st, c = self.settings, config
        N, dt = st.horizon, c.dt
        self.N = N
        A, B = np.eye(3), dt * np.eye(3)
        vh = st.speed_fraction * c.v_max * math.cos(math.pi / 8)  # octagon inscribed in the speed circle
        vz = st.speed_fraction * c.v_max * 0.5
        angles = np.arange(4) * math.pi / 4
        self._oct = np.stack([np.cos(angles), np.sin(angles), np.zeros(4)], axis=1)  # (4, 3)
        p = 5  # keep-out row + 4 octagon row pairs
        C = np.zeros((N + 1, p, 3))
        D = np.zeros((N, p, 3))
        D[:, 1:] = self._oct
        lb = np.full((N + 1, p), -np.inf)
        ub = np.full((N + 1, p), np.inf)
        lb[:N, 1:], ub[:N, 1:] = -vh, vh
        self._C, self._D, self._lb, self._ub = C, D, lb, ub
        goal = np.asarray(c.goal)
        self._goal = goal
        self.mpc = LinearMPC(
            (A, B), st.position_weight * np.eye(3), st.input_weight * np.eye(3), N, st.terminal_weight * np.eye(3),
            u_min=[-c.v_max, -c.v_max, -vz], u_max=[c.v_max, c.v_max, vz], solver=st.solver,
            x_ref=goal, rate_weight=st.rate_weight if st.rate_weight > 0 else None,
            constraints=(C, D, lb, ub), soft_constraints=True, slack_weights=(st.slack_weight, 0.1 * st.slack_weight),
        )  # fmt: skip
        self._R = c.collision_radius + st.margin
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the last plan and input (the MPC is deterministic; ``seed`` is unused).

        Parameters
        ----------
        seed : int, optional
            Ignored.
        """
        self.mpc.reset()
        self._plan_x: np.ndarray | None = None
        self._k = 0
        self.last_result = None
        self.fallbacks = 0

    def _obstacle_path(self, obs: np.ndarray) -> np.ndarray:
        """Predicted obstacle centres at stages 0..N, ``(N+1, 3)``."""
        c, N = self.config, self.N
        if self.settings.predictor == "scenario":
            env = self.env.unwrapped
            t = env.time + c.dt * np.arange(N + 1)
            pos, _ = obstacle_state(env.scenario, t)
            return pos
        _, o, v = positions_from_obs(obs, c)
        return o + c.dt * np.arange(N + 1)[:, None] * v

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action (velocity command / ``v_max``, in [-1, 1]^3) for observation ``obs``.

        Parameters
        ----------
        obs : numpy.ndarray
            The env's observation (9-D or 12-D).

        Returns
        -------
        numpy.ndarray, shape (3,)
        """
        c, N = self.config, self.N
        p_u, _, _ = positions_from_obs(obs, c)
        obst = self._obstacle_path(obs)
        # Linearisation points: the last plan shifted by one step, else the straight line to the goal.
        if self._plan_x is not None:
            pbar = np.vstack([self._plan_x[1:], self._plan_x[-1:]])
            pbar = pbar + (p_u - pbar[0])
        else:
            to_goal = self._goal - p_u
            dist = np.linalg.norm(to_goal)
            step = min(c.v_max * c.dt, dist / N) if dist > 0 else 0.0
            pbar = p_u + np.arange(N + 1)[:, None] * step * (to_goal / max(dist, 1e-12))
        # a linearisation point on the axis: push away along the normal to the goal direction
        g = self._goal[:2] - p_u[:2]
        away = np.array([-g[1], g[0]]) if np.linalg.norm(g) > 0 else np.array([0.0, 1.0])
        n, b = keepout_halfspaces(pbar[:, :2], obst[:, :2], self._R, away=away)
        C, lb = self._C, self._lb
        C[:, 0, :2] = n
        lb[:, 0] = b
        lb[0, 0] = -np.inf  # x_0 is the measurement
        try:
            res = self.mpc.solve(p_u, constraints=(C, self._D, lb, self._ub))
            u = res.u[0]
            self._plan_x = res.x
            self.last_result = res
        except MPCError:
            # A failed solve: head straight for the goal (counted, reported).
            self.fallbacks += 1
            self._plan_x = None
            g = self._goal - p_u
            u = c.v_max * g / max(np.linalg.norm(g), 1e-12)
        self._k += 1
        return np.clip(u / c.v_max, -1.0, 1.0)


def path_metrics(positions: np.ndarray, clearances: np.ndarray, dt: float, reached: bool) -> dict[str, float]:
    """Path length, time to goal and minimum clearance of one flight.

    Parameters
    ----------
    positions : numpy.ndarray
        ``(T+1, 3)`` UAV positions, start included.
    clearances : numpy.ndarray
        ``(T+1,)`` horizontal clearance ``d_ou - R`` at each position.
    dt : float
        Step length (s).
    reached : bool
        Whether the goal was reached (time to goal is NaN otherwise).

    Returns
    -------
    dict
        ``path_length`` (m), ``time_to_goal`` (s), ``min_clearance`` (m).
    """
    length = float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1)))
    return {
        "path_length": length,
        "time_to_goal": (len(positions) - 1) * dt if reached else float("nan"),
        "min_clearance": float(np.min(clearances)),
    }


def evaluate_uav_baseline(
    n_scenarios: int = 20, *, settings: UAVMPCSettings | None = None, **env_overrides: Any
) -> list[dict[str, Any]]:
    """Fly the baseline on the fixed evaluation scenarios and the paper's test obstacle with the harness.

    Parameters
    ----------
    n_scenarios : int, default 20
        How many of :func:`mpc_bridge.envs.uav.evaluation_scenarios` (seed 0) to fly, then ``"test"``.
    settings : UAVMPCSettings, optional
        Controller settings.
    **env_overrides
        ``UAVConfig`` fields (``action_mode`` is forced to ``"velocity"``).

    Returns
    -------
    list of dict
        One row per flight: ``scenario, success, collisions, return, steps, path_length, time_to_goal,
        min_clearance, median_step_ms, fallbacks``.
    """
    from mpc_bridge.evaluation import evaluate

    check_positive("n_scenarios", n_scenarios, integer=True)
    env_overrides["action_mode"] = "velocity"
    env = gym.make("mpc_bridge/UAVObstacle-v0", **env_overrides)
    ctrl = UAVKeepOutMPC(env=env, settings=settings)
    labels: list[Any] = list(range(n_scenarios)) + ["test"]
    rows = []
    for label in labels:
        res = evaluate(ctrl, env, episodes=1, options={"scenario": label}, keep_trajectories=True)
        ep = res.episodes[0]
        p, o, _ = positions_from_obs(ep.observations, env.unwrapped.config)
        clear = np.linalg.norm(p[:, :2] - o[:, :2], axis=1) - env.unwrapped.config.collision_radius
        pos = env.unwrapped.path  # exact positions flown (the obs-based ones are for clearance only)
        clear_exact = _clearances(pos, env.unwrapped)
        rows.append(
            {
                "scenario": label,
                "success": bool(ep.success),
                "collisions": ep.collisions,
                "return": ep.ret,
                "steps": ep.length,
                **path_metrics(pos, clear_exact, env.unwrapped.config.dt, bool(ep.last_info["reached_goal"])),
                "obs_min_clearance": float(np.min(clear)),
                "median_step_ms": 1e3 * float(np.median(ep.step_times)),
                "fallbacks": ctrl.fallbacks,
            }
        )
    env.close()
    return rows


def _clearances(path: np.ndarray, env: Any) -> np.ndarray:
    t = env.config.dt * np.arange(len(path))
    pos, _ = obstacle_state(env.scenario, t)
    return np.linalg.norm(path[:, :2] - pos[:, :2], axis=1) - env.config.collision_radius


class ConstantAction:
    """The same action at every step (a ``Controller``): the best constant action is the UAV's bar to beat.

    Parameters
    ----------
    action : array_like, shape (3,)
        The action, in [-1, 1]^3.
    """

    def __init__(self, action: Any) -> None:
        a = np.asarray(action, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1):
            raise ValueError(f"action must be 3 finite numbers in [-1, 1], got {action!r}")
        self.action = a

    def reset(self, seed: int | None = None) -> None:
        """Nothing to forget.

        Parameters
        ----------
        seed : int, optional
            Ignored.
        """

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The constant action.

        Parameters
        ----------
        obs : numpy.ndarray
            Ignored.

        Returns
        -------
        numpy.ndarray
        """
        return self.action.copy()


class RandomAction:
    """Uniform random actions in [-1, 1]^3 (a ``Controller``), seeded by :meth:`reset`.

    Parameters
    ----------
    seed : int, default 0
        Seed used until :meth:`reset` gives another.
    """

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Reseed (when ``seed`` is given).

        Parameters
        ----------
        seed : int, optional
            New seed.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """A uniform random action.

        Parameters
        ----------
        obs : numpy.ndarray
            Ignored.

        Returns
        -------
        numpy.ndarray
        """
        return self.rng.uniform(-1.0, 1.0, 3)


def constant_action_success(
    controller: Any, n_train: int = 300, n_eval: int = 20, seed: int = 0, **env_overrides: Any
) -> dict[str, float]:
    """Success rates of a controller over training resets, the evaluation list and the test obstacle.

    Parameters
    ----------
    controller : Controller
        E.g. :class:`ConstantAction` or :class:`RandomAction`.
    n_train : int, default 300
        Training resets (seeded by the harness from ``seed``).
    n_eval : int, default 20
        Evaluation scenarios ``0 .. n_eval-1``.
    seed : int, default 0
        Harness seed of the training resets.
    **env_overrides
        ``UAVConfig`` fields.

    Returns
    -------
    dict
        ``train`` (rate), ``eval`` (count of successes), ``test`` (1.0 or 0.0), ``train_return`` (mean),
        ``eval_return`` (mean), ``test_min_clearance`` (m).
    """
    from mpc_bridge.evaluation import evaluate

    env = gym.make("mpc_bridge/UAVObstacle-v0", **env_overrides)
    train = evaluate(controller, env, episodes=n_train, seed=seed)
    ev = evaluate(controller, env, episodes=n_eval, options=[{"scenario": k} for k in range(n_eval)])
    test = evaluate(controller, env, episodes=1, options={"scenario": "test"})
    clear = _clearances(env.unwrapped.path, env.unwrapped)
    env.close()
    return {
        "train": float(np.mean(train.success)),
        "eval": float(np.sum(ev.success)),
        "test": float(test.success[0]),
        "train_return": float(np.mean(train.returns)),
        "eval_return": float(np.mean(ev.returns)),
        "test_min_clearance": float(np.min(clear)),
    }


def main(argv: list[str] | None = None) -> None:  # pragma: no cover - a report script
    """Print the baseline tables.

    ``python -m studies.baselines.uav [scenario|constant_velocity]`` flies the MPC on the 20 evaluation
    scenarios and the test obstacle; ``python -m studies.baselines.uav train [predictor] [n]`` on ``n`` training
    resets; ``python -m studies.baselines.uav constant [n_train]`` measures the constant actions 0 and 1 and
    random actions (ifds mode).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).
    """
    import sys

    args = sys.argv[1:] if argv is None else argv
    mode = args[0] if args else "scenario"
    if mode == "train":
        from mpc_bridge.evaluation import evaluate

        predictor = args[1] if len(args) > 1 else "scenario"
        n = int(args[2]) if len(args) > 2 else 300
        env = gym.make("mpc_bridge/UAVObstacle-v0", action_mode="velocity")
        ctrl = UAVKeepOutMPC(env=env, predictor=predictor)
        res = evaluate(ctrl, env, episodes=n, seed=0)
        s = res.summary()
        print(f"MPC ({predictor}) on {n} training resets: success {s['success_rate']:.3f}, episodes with a collision "
              f"{s['episodes_with_collision']}, return {s['return_mean']:.2f}, compute median "
              f"{s['compute_ms_median']:.2f} ms / p95 {s['compute_ms_p95']:.2f} ms per step, "
              f"fallbacks {ctrl.fallbacks}")
        return
    if mode == "constant":
        n_train = int(args[1]) if len(args) > 1 else 300
        for name, ctrl in [("action 0", ConstantAction(np.zeros(3))), ("action 1", ConstantAction(np.ones(3))),
                           ("random", RandomAction(0))]:
            r = constant_action_success(ctrl, n_train=n_train)
            print(f"{name}: train {r['train']:.3f} ({n_train} resets, return {r['train_return']:.2f}), "
                  f"eval {r['eval']:.0f}/20 (return {r['eval_return']:.2f}), test {'ok' if r['test'] else 'fail'} "
                  f"(min clearance {r['test_min_clearance']:.3f} m)")
        return
    rows = evaluate_uav_baseline(settings=UAVMPCSettings(predictor=mode))
    keys = ["scenario", "success", "collisions", "steps", "path_length", "time_to_goal", "min_clearance",
            "median_step_ms", "fallbacks"]  # fmt: skip
    print("| " + " | ".join(keys) + " |")
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    ok = [r for r in rows if r["scenario"] != "test"]
    good = [r for r in rows if r["success"]]
    print(f"success {sum(r['success'] for r in ok)}/{len(ok)} evaluation, test {rows[-1]['success']}; "
          f"over successful flights: path length {np.mean([r['path_length'] for r in good]):.3f} m mean, "
          f"time to goal {np.mean([r['time_to_goal'] for r in good]):.2f} s mean, "
          f"min clearance {min(r['min_clearance'] for r in rows):.3f} m (worst flight)")


if __name__ == "__main__":  # pragma: no cover
    main()


class AffineMPC:
    """LinearMPC on an identified affine model ``x+ = A x + B u + c`` (``dynamics=(A, B, c)`` at every solve).

    Used where the controller owns the constraint rows of the state (the keep-out MPC); elsewhere an identified
    affine model is folded into an LTI model on ``(x, 1)``, which needs no per-solve matrix update.

    Parameters
    ----------
    mpc : linear_mpc.LinearMPC
        Built on ``(A, B)``.
    c : numpy.ndarray
        The affine term.
    """

    def __init__(self, mpc: Any, c: np.ndarray) -> None:
        self.mpc = mpc
        N = mpc.N
        self._dyn = (np.repeat(mpc.A[None], N, 0), np.repeat(mpc.B[None], N, 0), np.repeat(c[None], N, 0))

    def solve(self, x0: Any, **kwargs: Any) -> Any:
        """:meth:`LinearMPC.solve` with the affine dynamics."""
        return self.mpc.solve(x0, dynamics=self._dyn, **kwargs)

    def control(self, x0: Any) -> np.ndarray:
        """First planned input."""
        return self.solve(x0).u[0].copy()

    def reset(self, seed: int | None = None) -> None:
        """Forget the warm start."""
        self.mpc.reset()


def keepout_controller(plant: Any, env: gym.Env) -> UAVKeepOutMPC:
    """The keep-out MPC on the true point-mass model (the UAV plant's own true-model controller, SPEC 12).

    Parameters
    ----------
    plant : mpc_bridge.plant.Plant
        The UAV's declaration (unused: the keep-out MPC reads the env's configuration).
    env : gymnasium.Env
        The velocity-mode env, still nominal (its scenario predictor reads the nominal obstacle path).

    Returns
    -------
    UAVKeepOutMPC
    """
    return UAVKeepOutMPC(env=env)


def identified_keepout_controller(plant: Any, env: gym.Env, model: Any) -> UAVKeepOutMPC:
    """The keep-out MPC with its point-mass model replaced by an identified affine ``(A, B, c)``.

    Parameters
    ----------
    plant : mpc_bridge.plant.Plant
        The UAV's declaration.
    env : gymnasium.Env
        The velocity-mode env, still nominal.
    model : linear_mpc.identification.LinearModel
        The least-squares model of the positions.

    Returns
    -------
    UAVKeepOutMPC
        With ``terminal_note`` saying which terminal weight it uses.
    """
    ctrl = UAVKeepOutMPC(env=env)
    st, c = ctrl.settings, ctrl.config
    vz = st.speed_fraction * c.v_max * 0.5
    mpc = LinearMPC(
        (model.A, model.B), st.position_weight * np.eye(3), st.input_weight * np.eye(3), ctrl.N,
        st.terminal_weight * np.eye(3), u_min=[-c.v_max, -c.v_max, -vz], u_max=[c.v_max, c.v_max, vz],
        solver=st.solver, x_ref=np.asarray(c.goal), rate_weight=st.rate_weight if st.rate_weight > 0 else None,
        constraints=(ctrl._C, ctrl._D, ctrl._lb, ctrl._ub), soft_constraints=True,
        slack_weights=(st.slack_weight, 0.1 * st.slack_weight),
    )
    ctrl.mpc = AffineMPC(mpc, model.c)
    ctrl.terminal_note = f"{st.terminal_weight:g} I (the keep-out MPC's)"
    return ctrl
