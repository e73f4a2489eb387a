"""The elastic form of the MIQPCC: L1 slacks on the state chance constraints, eq. (14e).

When the tightened problem has no plan (from a measured state in closed loop, or a task
that asks too much), the elastic problem says which state constraints must give, at which
steps, and by how much.  Every one-sided row of eq. (14e) gets a slack ``s_l >= 0`` in the
units of its own left-hand side (the row is divided by ``||a_l||``):

.. math::

    a_l^\\top \\bar x_{k_l} \\le b_l - \\alpha_l \\kappa_l + \\|a_l\\| s_l, \\qquad
    \\min\\; J(\\bar x, u) + \\rho \\sum_l s_l .

Everything else of eq. (14) stays hard: the dynamics, the input box, the λ bounds and the
mode rows (14f)-(14i).  The L1 penalty is *exact*: for ρ above the largest multiplier of
the state rows, a task that is feasible gets ``s = 0`` and the MIQPCC's own optimum, and an
infeasible one the plan that violates least (in the weighted L1 sense).  :data:`PENALTY` is
the default ρ, checked on the presets and ``examples/soft_landing.toml`` to give zero slack
and the MIQPCC's optimum where a plan exists (``tests/test_mpc.py``).

The base model is compiled with the paper's formulation: the strengthened options derive
bounds and fix modes from the hard rows (14e), which would be wrong once they are elastic.
The slacks are the layout block ``"slack"`` (one per one-sided inequality, in the order of
``task.inequalities()``, unless ``groups`` lets rows share one).  A point is verified against the model with the right-hand sides
it relaxed (:func:`relaxed_margins`), so a verified elastic plan is exactly feasible for the
task with those bounds loosened by its slack and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import TaskError
from sdlcs.formulations.base import Compiled, PointMargins
from sdlcs.formulations.common import Margins
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.solvers.miqp import Block

__all__ = ["compile_elastic", "relaxed_margins", "Relaxer", "Relaxation", "explain", "PENALTY", "ELASTIC_BASES", "SLACK_TOL"]

#: Default exact-penalty weight ρ per unit of slack (a unit of the row's own left-hand side).
PENALTY = 1e6

#: The compilers an elastic model can be built on.
ELASTIC_BASES = ("miqpcc", "deterministic")

#: Slack below this (times max(1, |b|)) counts as none.
SLACK_TOL = 1e-7

_ROW = "14e state chance constraint"


def compile_elastic(system: SDLCS, task: Task, *, base: str = "miqpcc", penalty: float | None = None,
                    groups: Any = None, **options: Any) -> Compiled:
    """Compile the elastic MIQPCC (module docstring).

    Parameters
    ----------
    system, task
    base : {"miqpcc", "deterministic"}
        The model made elastic: eq. (14) or its deterministic twin.
    penalty : float, optional
        ρ, default :data:`PENALTY`.
    groups : array_like of int (L,), optional
        The slack column of each one-sided inequality (default: one each).  Rows that share
        a column share one slack: the penalty then prices the largest violation among them
        (the MPC's terminal-set rows past the task's horizon share one per row of the task).
    **options
        Options of the base compiler; ``formulation`` defaults to "paper", and the options
        that derive bounds from the rows (14e) are refused.

    Raises
    ------
    TaskError
        An unknown base, a bad penalty, or options that would strengthen with the hard rows.
    InfeasibleTaskError
        From the Lemma IV.1 precheck (the complementarity pairs, which stay hard).
    """
    from sdlcs.formulations.miqpcc import compile_deterministic, compile_miqpcc, resolve_options

    if base not in ELASTIC_BASES:
        raise TaskError(f"elastic: base must be one of {ELASTIC_BASES}, got {base!r}")
    rho = PENALTY if penalty is None else penalty
    if isinstance(rho, bool) or not isinstance(rho, (int, float, np.floating)) or not (np.isfinite(rho) and rho > 0):
        raise TaskError(f"elastic: penalty must be a positive number, got {penalty!r}")
    opts = {"formulation": "paper", **options}
    full = resolve_options(**opts)
    if options.get("allocation", "uniform") != "uniform":
        raise TaskError(f"elastic: allocation={options['allocation']!r} is not available (a joint allocation's "
                        "shares are verified on the hard rows); use allocation='uniform'")
    if full["bounds"] == "lp" or full["fix_modes"] or full["cutoff"] or full["start"] is not None:
        raise TaskError("elastic: the options bounds='lp', fix_modes, cutoff and start derive from the hard state "
                        "rows (14e); use the paper's formulation (the default here)")
    comp = (compile_miqpcc if base == "miqpcc" else compile_deterministic)(system, task, **opts)
    prob = comp.problem
    rows = np.array([i for i, nm in enumerate(prob.row_names_in) if nm == _ROW], int)
    ineq = comp.margins.ineq
    if rows.size != len(ineq):
        raise TaskError(f"elastic: found {rows.size} state rows for {len(ineq)} inequalities")
    L = rows.size
    n = prob.n
    grp = np.arange(L) if groups is None else np.asarray(groups, dtype=int)
    if grp.shape != (L,) or (L and (grp.min() < 0 or np.unique(grp).size != grp.max() + 1)):
        raise TaskError(f"elastic: groups must give each of the {L} inequalities a slack column 0..G-1, every "
                        "column used")
    G = int(grp.max()) + 1 if L else 0
    norm = np.linalg.norm(ineq.a, axis=1) if L else np.zeros(0)
    norm = np.where(norm > 0, norm, 1.0)
    S = sp.csr_matrix((-norm, (rows, n + grp)), shape=(prob.A_in.shape[0], n + G))
    A_in = (sp.hstack([prob.A_in, sp.csr_matrix((prob.A_in.shape[0], G))], format="csr") + S).tocsr()
    A_eq = sp.hstack([prob.A_eq, sp.csr_matrix((prob.A_eq.shape[0], G))], format="csr")
    P = sp.block_diag([prob.P, sp.csc_matrix((G, G))], format="csc")
    lay = {**prob.layout, "slack": Block(n, (G,))}
    new = replace(prob, P=P, q=np.concatenate([prob.q, np.full(G, float(rho))]), A_eq=A_eq, A_in=A_in,
                  lb=np.concatenate([prob.lb, np.zeros(G)]), ub=np.concatenate([prob.ub, np.full(G, np.inf)]),
                  integer=np.concatenate([prob.integer, np.zeros(G, bool)]), layout=lay,
                  priority=None if prob.priority is None else np.concatenate([prob.priority, np.zeros(G, int)]),
                  start=None, refine=None, indicators=None,
                  meta={**prob.meta, "method": f"elastic-{base}", "penalty": float(rho)})
    info = {**comp.info, "elastic": {"base": base, "penalty": float(rho), "rows": int(L), "columns": G}}
    return replace(comp, method=f"elastic-{base}", problem=new, options={**comp.options, "base": base,
                                                                          "penalty": float(rho)}, info=info,
                   finish=Relaxer(comp.margins, norm, grp))


def relaxed_margins(margins: Margins, slack: np.ndarray, norm: np.ndarray | None = None) -> Margins:
    """``margins`` with every state row's right-hand side loosened by its slack (``||a_l|| s_l``)."""
    s = np.maximum(np.asarray(slack, float), 0.0)
    nrm = np.ones_like(s) if norm is None else norm
    return replace(margins, tightening=margins.tightening - nrm * s)


@dataclass(frozen=True, eq=False)
class Relaxer:
    """The :attr:`~sdlcs.formulations.base.Compiled.finish` hook of an elastic model.

    A point is verified against the margins loosened by its own slack (its plan carries the
    model's margins, and its slack per row in ``info``).

    Attributes
    ----------
    margins : Margins
    norm : ndarray (L,)
        ||a_l|| of each row: a slack is in the row's own units.
    groups : ndarray of int (L,)
        The slack column of each row.
    """

    margins: Margins
    norm: np.ndarray
    groups: np.ndarray

    def rows(self, slack: np.ndarray) -> np.ndarray:
        """The slack of every one-sided inequality from the slack columns."""
        s = np.maximum(np.asarray(slack, float), 0.0)
        return s[self.groups] if s.size else np.zeros(self.groups.shape)

    def __call__(self, compiled: Any, point: np.ndarray) -> PointMargins:
        sol = compiled.problem.extract(np.asarray(point, float))
        s = self.rows(sol.get("slack", np.zeros(0)))
        return PointMargins(compiled.task, self.margins, relaxed_margins(self.margins, s, self.norm),
                            {"slack": s.copy(), "slack_total": float(s.sum())})


@dataclass(frozen=True)
class Relaxation:
    """One state constraint that must be relaxed: which row, at which step, by how much.

    Attributes
    ----------
    name : str
        The one-sided inequality (``"x1 <= 0.05 @k=3"``; see ``Task.inequalities``).
    constraint : str
        The chance constraint it comes from.
    step : int
        k of the row.
    bound : float
        The task's bound b_l (untightened).
    tightened : float
        The bound of eq. (14e), b_l − α_l κ_l.
    slack : float
        By how much the tightened bound must move (units of the row's left-hand side).
    """

    name: str
    constraint: str
    step: int
    bound: float
    tightened: float
    slack: float

    @property
    def sense(self) -> str:
        """"<=" for an upper bound, ">=" for a lower bound (stored as ``-a' x <= -lo``)."""
        return ">=" if " >= " in self.name else "<="

    def line(self) -> str:
        """One line for people, in the constraint's own sense and units."""
        sg = -1.0 if self.sense == ">=" else 1.0
        word = "lower" if sg < 0 else "upper"
        return (f"{self.name}: relax by {self.slack:.4g} (the tightened {word} bound {sg * self.tightened:.6g} must "
                f"move to {sg * (self.tightened + self.slack):.6g}; the task's own bound is {sg * self.bound:.6g})")


def explain(task: Task, margins: Margins, slack: np.ndarray, tol: float = SLACK_TOL) -> list[Relaxation]:
    """The rows with slack above ``tol · max(1, |b|)``, largest first."""
    ineq = margins.ineq
    s = np.asarray(slack, float)
    norm = np.linalg.norm(ineq.a, axis=1) if len(ineq) else np.zeros(0)
    out = []
    for l in np.argsort(-s):
        amount = float(s[l] * (norm[l] if norm[l] > 0 else 1.0))
        if amount <= tol * max(1.0, abs(float(ineq.b[l]))):
            break
        out.append(Relaxation(name=ineq.names[l], constraint=task.constraints[int(ineq.constraint[l])].name,
                              step=int(ineq.k[l]), bound=float(ineq.b[l]), tightened=float(margins.b_tight[l]),
                              slack=amount))
    return out
