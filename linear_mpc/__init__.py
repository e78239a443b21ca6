"""linear_mpc: classical MPC (equ5, equ6) on linear models.

LTI and LTV (affine) linear MPC with box, soft and polytopic constraints, references and an input-rate
penalty, on three backends (OSQP sparse, DAQP condensed dense, CasADi conic); the DARE terminal cost;
successive linearisation of a nonlinear CasADi model and a CasADi+IPOPT nonlinear MPC as the true-model
reference; and a python-control interface.

Cost convention, every backend: ``J = sum_{k<N} (x_k'G x_k + u_k'E u_k) + x_N'P x_N`` (no 1/2).

Quick guide
-----------
``LinearMPC(model, G, E, N, P=None | array | "dare", *, x_min, x_max, u_min, u_max, solver="osqp")``; ``model`` is
a ``control.StateSpace`` (discrete as is, continuous with ``dt=``) or a tuple ``(A, B)``. ``Q``/``R`` are
aliases of ``G``/``E``. ``mpc.solve(x0)`` returns an :class:`MPCResult` (``u`` (N, m), ``x`` (N+1, n),
``cost``, ``status``, ``solve_time``, ``iterations``, ``slack_x``/``slack_c``, ``fallback``); ``mpc.control(x0)``
is ``u[0]``. Controller protocol: ``reset(seed=None)``, ``act(obs)``.

- State bounds apply to ``x_1 .. x_N`` (``x_0`` is the measurement); input bounds to ``u_0 .. u_{N-1}``, always
  hard. ``soft_x=True`` (or a mask) softens state bounds, penalty ``l1 s + l2 s^2`` (``slack_weights``).
- References: ``x_ref``/``u_ref`` at construction or per ``solve`` ((n,) or (N+1, n); (m,) or (N, m)).
  ``rate_weight=R_d`` adds ``sum (u_k - u_{k-1})'R_d(u_k - u_{k-1})`` with ``u_{-1} = u_prev`` (default: the last
  planned first input).
- LTV and affine dynamics per solve: ``solve(x0, dynamics=(A_k, B_k, c_k))`` for
  ``x_{k+1} = A_k x_k + B_k u_k + c_k``, stacks over k = 0..N-1 or single matrices. OSQP updates matrix values
  only; nonzeros outside the model's pattern grow it once (``dynamics_sparsity="dense"`` avoids that).
- Polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k`` (k = 0..N, no ``D`` at N): declare ``p`` with
  ``constraints=(C, D, lb, ub)`` or ``n_constraints=p``, give values per solve with ``constraints=``;
  ``soft_constraints=True`` softens them.
- Errors: :class:`InfeasibleError` (``bound``, ``step``, ``component``, ``violation``: from a relaxed problem
  in which every state/polytopic bound is soft), :class:`SolverError` (a solver stopping early, with its
  status), ``ValueError`` for bad input, ``TypeError`` for unknown keywords. ``fallback="hold"|"shift"`` turns a
  failure into a reported fallback plan.
- :class:`SuccessiveLinearizationMPC` and :class:`NonlinearMPC` take ``f(x, u)`` (a ``casadi.Function`` or a
  callable on CasADi symbols; discrete, or continuous with ``dt`` and RK4). ``NonlinearMPC`` (IPOPT, bounds met
  exactly) takes LinearMPC's ``rate_weight``, ``constraints``, ``soft_x``, ``soft_constraints`` and ``slack_weights``.
- :func:`create_mpc_iosystem` / ``mpc.to_iosystem()``: a discrete-time ``control.NonlinearIOSystem`` (input: state,
  output: ``u_0``) for ``control.feedback(plant, ctrl, sign=1)`` and ``control.input_output_response``.
- :class:`OffsetFreeMPC`: offset-free tracking (disturbance model, Kalman filter from ``control.dlqe``, target
  calculator) around a :class:`LinearMPC`.
- Terminal sets ``terminal_set=None | "equality" | "invariant" | (H, h)`` (:mod:`linear_mpc.sets`), outputs
  ``C=, D=, Qy=, y_ref=, y_min=, y_max=``; state-only rows are never imposed on the measured ``x_0`` (the k = 0 rule).
- :class:`SafetyFilter` (:mod:`linear_mpc.safety`): ``sf.filter(x, u)`` changes a proposed input only as much as the
  constraints require (SPEC 13); ``sf.wrap(controller)`` filters any Controller.
- :mod:`linear_mpc.examples`: the OSQP docs quadcopter, python-control's MPT3 aircraft, a linearised cart-pole.
"""

from linear_mpc.errors import InfeasibleError, MPCError, SolverError
from linear_mpc.iosys import create_mpc_iosystem
from linear_mpc.models import as_discrete_model, discretize
from linear_mpc.mpc import LinearMPC, MPCResult, dare_terminal, is_stabilizable
from linear_mpc.nonlinear import NonlinearMPC, SuccessiveLinearizationMPC
from linear_mpc.offset_free import OffsetFreeMPC, disturbance_model
from linear_mpc.safety import SafetyFilter
from linear_mpc.sets import lqr_invariant_set, max_invariant_set

__all__ = [
    "LinearMPC",
    "MPCResult",
    "InfeasibleError",
    "SolverError",
    "MPCError",
    "discretize",
    "as_discrete_model",
    "dare_terminal",
    "is_stabilizable",
    "create_mpc_iosystem",
    "SuccessiveLinearizationMPC",
    "NonlinearMPC",
    "OffsetFreeMPC",
    "SafetyFilter",
    "disturbance_model",
    "max_invariant_set",
    "lqr_invariant_set",
]
