"""The MIQPCC of eq. (14) and its deterministic twin (problem (2) with the ε-relaxation).

Assembled directly as sparse matrices over the layout of :func:`~.common.layout`:

- (14b) x̄_{k+1} = A x̄_k + B u_k + C̄ λ_{k+1} + g, x̄_0 = x_s (by bounds);
- (14d) u_k in the input box, 0 <= λ_{k+1} <= λ_u;
- (14e) a_l' x̄_k <= b_l − α κ;
- (14f)-(14i) with one binary z_{k,i} = z_{k,i,0} (contact) and z_{k,i,1} = 1 − z:
  λ <= M z;  ζψ z + (ε + ηψ)(1 − z) <= ȳ;  ȳ <= (ε − ζψ) z + M (1 − z).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import TaskError
from ..miqp import MIQP
from ..system import SDLCS
from ..task import Task
from .base import Compiled, register
from .common import layout, linear_blocks, precheck, prepare

__all__ = ["compile_miqpcc", "compile_deterministic"]

log = logging.getLogger(__name__)


def _build(system: SDLCS, task: Task, stochastic: bool, method: str, big_m: str = "paper") -> Compiled:
    t0 = time.perf_counter()
    if big_m not in ("paper",):
        raise TaskError(f"big_m must be 'paper', got {big_m!r}")
    m = prepare(system, task, stochastic=stochastic)
    pre = precheck(system, task, m)
    N, nx, nu, nc = task.N, system.nx, system.nu, system.nc
    lay = layout(system, N)
    blk = linear_blocks(system, N, lay)
    n = blk["n"]
    M = task.M

    # objective (14a): Σ_{k<N} x̄'Qx̄ + u'Ru  ->  ½ v'Pv with P = 2 blockdiag
    Px = sp.block_diag([sp.kron(sp.identity(N), task.Q), sp.csr_matrix((nx, nx))])
    Pu = sp.kron(sp.identity(N), task.R)
    P = sp.block_diag([2.0 * Px, 2.0 * Pu, sp.csr_matrix((2 * N * nc, 2 * N * nc))], format="csc")
    P.eliminate_zeros()

    psi = m.psi.ravel()
    lo_c = m.zeta * psi                    # ȳ lower bound, contact
    hi_c = task.eps - m.zeta * psi         # ȳ upper bound, contact
    lo_f = task.eps + m.eta * psi          # ȳ lower bound, no contact
    Y, Z, L = blk["Y"], blk["Z"], blk["L"]
    h = blk["h"]
    rows = [
        (L - M * Z, np.zeros(N * nc), "14g lambda <= M z"),
        (-Y + sp.diags(lo_c - lo_f) @ Z, h - lo_f, "14h gap lower bound"),
        (Y + sp.diags(M - hi_c) @ Z, M - h, "14i gap upper bound"),
    ]
    ineq = m.ineq
    if len(ineq):
        rows.append((blk["X"](ineq.k, ineq.a), m.b_tight, "14e state chance constraint"))
    A_in = sp.vstack([r[0] for r in rows], format="csr")
    b_in = np.concatenate([r[1] for r in rows])
    names = tuple(nm for r in rows for nm in [r[2]] * r[0].shape[0])

    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    sx, su, sl, sz = (lay[k].slice for k in ("x", "u", "lam", "z"))
    lb[sx.start:sx.start + nx] = ub[sx.start:sx.start + nx] = task.x0
    lb[su] = np.tile(m.u_min, N)
    ub[su] = np.tile(m.u_max, N)
    lb[sl] = 0.0
    ub[sl] = np.tile(m.lambda_u, N)
    lb[sz] = 0.0
    ub[sz] = 1.0
    integer = np.zeros(n, bool)
    integer[sz] = True
    prob = MIQP(P=P, q=np.zeros(n), c=0.0, A_eq=blk["dyn"], b_eq=blk["dyn_rhs"], A_in=A_in, b_in=b_in,
                lb=lb, ub=ub, integer=integer, layout=lay, row_names_in=names,
                meta={"method": method, "big_m": big_m})
    build = time.perf_counter() - t0
    log.info("%s: %d variables (%d binary), %d equalities, %d inequalities, built in %.3f s",
             method, n, prob.n_integer, prob.A_eq.shape[0], prob.A_in.shape[0], build)
    return Compiled(method=method, kind="miqp", problem=prob, system=system, task=task, margins=m,
                    build_time=build, options={"big_m": big_m}, info={"precheck": pre})


@register("miqpcc")
def compile_miqpcc(system: SDLCS, task: Task, **options: Any) -> Compiled:
    """Compile the chance-constrained MIQP of eq. (14).

    Parameters
    ----------
    system : SDLCS
    task : Task
    big_m : {"paper"}
        The big-M rule.  "paper": one M for every row, as the paper writes it.

    Raises
    ------
    InfeasibleTaskError
        From the Lemma IV.1 precheck, before any solver runs.
    """
    return _build(system, task, True, "miqpcc", **options)


@register("deterministic")
def compile_deterministic(system: SDLCS, task: Task, **options: Any) -> Compiled:
    """Compile the deterministic twin: eq. (14) with Σ = 0 and ψ = 0 (only the ε-relaxation)."""
    return _build(system, task, False, "deterministic", **options)
