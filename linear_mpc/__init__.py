"""linear_mpc: classical MPC (equ5, equ6) on linear models.

LTI and LTV (affine) linear MPC with box, soft and polytopic constraints, references and an input-rate
penalty, on three backends (OSQP sparse, DAQP condensed dense, CasADi conic); the DARE terminal cost;
successive linearisation of a nonlinear CasADi model and a CasADi+IPOPT nonlinear MPC as the true-model
reference; and a python-control interface.

Cost convention, every backend: ``J = sum_{k<N} (x_k'G x_k + u_k'E u_k) + x_N'P x_N`` (no 1/2).
"""

from linear_mpc.errors import InfeasibleError, MPCError, SolverError
from linear_mpc.iosys import create_mpc_iosystem
from linear_mpc.models import as_discrete_model, discretize
from linear_mpc.mpc import LinearMPC, MPCResult, dare_terminal, is_stabilizable
from linear_mpc.nonlinear import NonlinearMPC, SuccessiveLinearizationMPC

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
]
