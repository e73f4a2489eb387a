"""The MIQPCC of eq. (14) and its deterministic twin (problem (2) with the ε-relaxation).

Assembled directly as sparse matrices over the layout of :func:`~.common.layout`:

- (14b) x̄_{k+1} = A x̄_k + B u_k + C̄ λ_{k+1} + g, x̄_0 = x_s (by bounds);
- (14d) u_k in the input box, 0 <= λ_{k+1} <= λ_u;
- (14e) a_l' x̄_k <= b_l − α κ;
- (14f)-(14i) with one binary z_{k,i} = z_{k,i,0} (contact) and z_{k,i,1} = 1 − z:
  λ <= M_g z;  ζψ z + (ε + ηψ)(1 − z) <= ȳ;  ȳ <= (ε − ζψ) z + M_i (1 − z).

Formulation options
-------------------
The paper writes one M for every row (``formulation="paper"``).  The default strengthens
the model without changing its feasible set in (x̄, u, λ, z), so the optimal objective is
the paper's (see ``docs/solve_speed.md`` for what each option measured):

``big_m="tight"``
    M_g = a valid bound of λ_{k+1,i} in contact, M_i = a valid bound of ȳ_{k+1,i} without
    contact, per row (from ``bounds``); λ and x̄ get the derived variable bounds.
``bounds="lp"`` | ``"interval"`` | ``None``
    How the bounds are derived: LP-based bound tightening on the relaxation
    (:func:`~.common.lp_bounds`, ``bound_rounds`` rounds), exact interval arithmetic on the
    reachable set (:func:`~.common.reachability_bounds`), or only the trivial min(λ_u, M).
``fix_modes=True``
    Fix z where Lemma IV.1 or the bounds rule a mode out.
``cuts="hull"`` | ``None``
    Per-step convex-hull inequalities of the mode disjunction of each coupled contact block
    (:func:`~.common.hull_cuts`): the friction blocks of the box and the dual manipulators.
``indicators=False``
    Also state the mode rows as indicator constraints (backends that have them use those
    instead of the big-M rows).
``priorities=True``
    Branching priorities on z: earlier steps first.
``start=None``
    A MIP start: a previous :class:`~sdlcs.plan.Plan`, a flat vector, or z alone (N, nc);
    a point that is infeasible for this model is passed as its modes only (a partial start
    that the backend completes).  Used to warm start a Δ sweep.
``rollout=True``
    Offer the backend a primal heuristic (:attr:`~sdlcs.solvers.miqp.MIQP.guess`,
    :mod:`~.rollout`): roll the mean LCS out under a relaxation's inputs, read the modes off
    the gaps and solve that mode sequence's QP.  It adds no row; the feasible set is unchanged.
``polish=True``
    With a feasible full start: first improve it by moving its mode switches
    (:func:`~sdlcs.solvers.modesearch.polish_modes`, fixed-mode QPs on HiGHS).
``cutoff=True``
    With a feasible full start of cost U: derive the LP bounds over the relaxation
    restricted to plans of cost <= U (optimization-based bound tightening,
    :func:`~.common.cutoff_rows`; needs a diagonal cost).  This removes only plans worse than
    a known feasible one, so the optimal objective is unchanged; the feasible set is not.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import TaskError
from sdlcs.solvers.miqp import MIQP, Indicators, is_diagonal
from sdlcs.solvers.modesearch import fixed_mode_qp, polish_modes
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.formulations.base import Compiled
from sdlcs.formulations.allocation import ALLOCATIONS, add_joint_allocation, joint_budget, loosest_margins
from sdlcs.formulations.rollout import CANDIDATES, RolloutGuess
from sdlcs.formulations.common import (Margins, layout, linear_blocks, mode_aware_spread, precheck, prepare,
                                      snap_outward)
from sdlcs.formulations.strengthen import (Cutoff, ModeBounds, hull_cuts, lp_bounds, reachability_bounds,
                                           trivial_bounds)

__all__ = ["compile_miqpcc", "compile_deterministic", "FORMULATIONS", "DEFAULT_OPTIONS", "resolve_options",
           "x0_free_options", "PROPAGATIONS", "propagation_margins"]

log = logging.getLogger(__name__)

#: The options of the paper's formulation (one M, nothing added).
PAPER_OPTIONS: dict[str, Any] = {"big_m": "paper", "bounds": None, "bound_rounds": 0, "fix_modes": False,
                                 "cuts": None, "indicators": False, "priorities": False, "start": None,
                                 "polish": False, "polish_qp": "daqp", "cutoff": False, "rollout": False,
                                 "rollout_candidates": CANDIDATES}

#: The strengthened combination that measured fastest (docs/solve_speed.md).
STRENGTHENED_OPTIONS: dict[str, Any] = {"big_m": "tight", "bounds": "lp", "bound_rounds": 2, "fix_modes": True,
                                        "cuts": "hull", "indicators": False, "priorities": False, "start": None,
                                        "polish": True, "polish_qp": "daqp", "cutoff": True, "rollout": True,
                                        "rollout_candidates": CANDIDATES}

#: The default: the strengthened formulation.  Its bounds were checked against the exact
#: maxima over the paper's MIQP (tests/test_formulation_options.py and docs/solve_speed.md).
DEFAULT_OPTIONS: dict[str, Any] = dict(STRENGTHENED_OPTIONS)

#: Named presets of options; explicit keyword arguments override them.
FORMULATIONS: dict[str, dict[str, Any]] = {"default": DEFAULT_OPTIONS, "paper": PAPER_OPTIONS,
                                           "strengthened": STRENGTHENED_OPTIONS}

_CHOICES = {"big_m": ("paper", "tight"), "bounds": (None, "interval", "lp"), "cuts": (None, "hull"),
            "polish_qp": ("daqp", "highs")}


def x0_free_options() -> dict[str, Any]:
    """Compiler options whose model does not depend on x0 except through x̄_0's bounds.

    A fixed-mode QP compiled once and reused for many initial states (the closed loop's
    re-plans, the risk allocation's trial QPs) must not carry bounds or fixed modes derived
    from one x0.  With the strengthened default (LP bound tightening, fixed modes) that is
    the paper's plain formulation.
    """
    return {"formulation": "paper"}


def resolve_options(formulation: str | None = None, **options: Any) -> dict[str, Any]:
    """The full option set: the preset ``formulation`` (default "default") with ``options`` on top.

    Raises
    ------
    TaskError
        Unknown preset, unknown option or a bad value.
    """
    name = "default" if formulation is None else formulation
    if name not in FORMULATIONS:
        raise TaskError(f"formulation must be one of {sorted(FORMULATIONS)}, got {formulation!r}")
    out = dict(FORMULATIONS[name])
    unknown = set(options) - set(out)
    if unknown:
        raise TaskError(f"unknown MIQPCC option(s) {sorted(unknown)}; the options are {sorted(out)} and formulation")
    out.update(options)
    for k, allowed in _CHOICES.items():
        if out[k] not in allowed:
            raise TaskError(f"{k} must be one of {allowed}, got {out[k]!r}")
    for k in ("fix_modes", "indicators", "priorities", "polish", "cutoff", "rollout"):
        if not isinstance(out[k], (bool, np.bool_)):
            raise TaskError(f"{k} must be True or False, got {out[k]!r}")
        out[k] = bool(out[k])
    cand = out["rollout_candidates"]
    if isinstance(cand, str) or not isinstance(cand, (tuple, list)) or not cand \
            or any(c not in CANDIDATES for c in cand) or len(set(cand)) != len(cand):
        raise TaskError(f"rollout_candidates must be a non-empty sequence of distinct names from {CANDIDATES}, "
                        f"got {cand!r}")
    out["rollout_candidates"] = tuple(cand)
    try:
        out["bound_rounds"] = int(out["bound_rounds"])
    except (TypeError, ValueError):
        raise TaskError(f"bound_rounds must be an integer, got {out['bound_rounds']!r}") from None
    if out["bound_rounds"] < 0:
        raise TaskError(f"bound_rounds must be >= 0, got {out['bound_rounds']}")
    return out


def _derive_bounds(system: SDLCS, task: Task, m: Any, pre: dict[str, np.ndarray], opts: dict[str, Any],
                   cutoff: Cutoff | None = None) -> ModeBounds:
    if opts["bounds"] is None:
        return trivial_bounds(system, task, m, pre)
    b = reachability_bounds(system, task, m, pre)
    if opts["bounds"] == "lp" and opts["bound_rounds"] > 0:
        b = lp_bounds(system, task, m, b, rounds=opts["bound_rounds"], cutoff=cutoff)
    return b


def _start_vector(start: Any, n: int, lay: dict[str, Any], N: int, nc: int) -> tuple[np.ndarray | None, str | None]:
    """Turn a ``start`` option into a flat vector (NaN = not given) and a label for provenance."""
    if start is None:
        return None, None
    if isinstance(start, str):
        raise TaskError(f"start must be None, a Plan, a flat vector or modes z of shape ({N}, {nc}); got {start!r}")
    if hasattr(start, "z") and hasattr(start, "x") and hasattr(start, "u") and hasattr(start, "lam"):
        v = np.full(n, np.nan)
        for name in ("x", "u", "lam", "z"):
            arr = np.asarray(getattr(start, name), float)
            if arr.size != lay[name].size:
                raise TaskError(f"start plan's {name} has {arr.size} entries, the model needs {lay[name].size}")
            v[lay[name].slice] = arr.ravel()
        return v, "plan"
    arr = np.asarray(start, dtype=float)
    if arr.size == n:
        return arr.ravel().copy(), "vector"
    if arr.size == N * nc:
        v = np.full(n, np.nan)
        v[lay["z"].slice] = np.round(arr.ravel())
        return v, "modes"
    raise TaskError(f"start has {arr.size} entries; give a Plan, a flat vector of {n} or modes z of shape ({N}, {nc})")


def _objective(task: Task, N: int, nx: int, K: int) -> sp.csc_matrix:
    """(14a): Σ_{k<N} x̄'Qx̄ + u'Ru  ->  ½ v'Pv with P = 2 blockdiag."""
    Px = sp.block_diag([sp.kron(sp.identity(N), task.Q), sp.csr_matrix((nx, nx))])
    Pu = sp.kron(sp.identity(N), task.R)
    P = sp.block_diag([2.0 * Px, 2.0 * Pu, sp.csr_matrix((2 * K, 2 * K))], format="csc")
    P.eliminate_zeros()
    return P


def _assemble(system: SDLCS, task: Task, m: Any, blk: dict[str, Any], lay: dict[str, Any], bnd: ModeBounds,
              opts: dict[str, Any]) -> dict[str, Any]:
    """The rows (14e)-(14i) (+ hull cuts) and variable bounds for the bounds ``bnd``."""
    N, nx = task.N, system.nx
    n = blk["n"]
    M = task.M
    K = N * system.nc
    psi = m.psi.ravel()
    lo_c = m.zeta * psi                    # ȳ lower bound, contact
    hi_c = task.eps - m.zeta * psi         # ȳ upper bound, contact
    lo_f = task.eps + m.eta * psi          # ȳ lower bound, no contact
    Y, Z, L = blk["Y"], blk["Z"], blk["L"]
    h = blk["h"]
    fixed = bnd.fixed.ravel()
    if opts["big_m"] == "tight":
        Mg = np.where(fixed == 0, M, bnd.lam_hi.ravel())
        Mi = np.where(fixed == 1, M, np.maximum(bnd.y_hi_free.ravel(), hi_c))
    else:
        Mg = np.full(K, M)
        Mi = np.full(K, M)
    rows = [
        (L - sp.diags(Mg) @ Z, np.zeros(K), "14g lambda <= M z"),
        (-Y + sp.diags(lo_c - lo_f) @ Z, h - lo_f, "14h gap lower bound"),
        (Y + sp.diags(Mi - hi_c) @ Z, Mi - h, "14i gap upper bound"),
    ]
    ineq = m.ineq
    if len(ineq):
        rows.append((blk["X"](ineq.k, ineq.a), m.b_tight, "14e state chance constraint"))
    cut_info: dict[str, Any] = {}
    if opts["cuts"] == "hull":
        Ac, bc, cut_info = hull_cuts(system, task, m, bnd, lay)
        if Ac.shape[0]:
            rows.append((Ac, bc, "hull cut (valid)"))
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
    if opts["big_m"] == "tight":
        # variable bounds: λ by its contact bound (0 where contact is ruled out), x̄ by the reachable set
        ub[sl] = np.minimum(ub[sl], np.where(fixed == 0, 0.0, bnd.lam_hi.ravel()))
        xl, xh = bnd.x_lo.ravel(), bnd.x_hi.ravel()
        mag = 1.0 + np.abs(np.where(np.isfinite(xl), xl, 0.0)) + np.abs(np.where(np.isfinite(xh), xh, 0.0))
        # a state the dynamics pin down (zero width) keeps no bound: it is implied, and a
        # hair-thin box only invites rounding trouble
        use = np.isfinite(xl) & np.isfinite(xh) & (xh - xl > 1e-6 * mag)
        pad = 1e-7 * mag
        # (on a power-of-two grid, outward: the same bounds whatever the BLAS kernel)
        lb[sx] = np.maximum(lb[sx], snap_outward(np.where(use, xl - pad, -np.inf), up=False))
        ub[sx] = np.minimum(ub[sx], snap_outward(np.where(use, xh + pad, np.inf), up=True))
        lb[sx.start:sx.start + nx] = ub[sx.start:sx.start + nx] = task.x0
    if opts["fix_modes"]:
        zl, zu = lb[sz].copy(), ub[sz].copy()
        zl[fixed == 1] = 1.0
        zu[fixed == 0] = 0.0
        lb[sz], ub[sz] = zl, zu
    return {"A_in": A_in, "b_in": b_in, "names": names, "lb": lb, "ub": ub, "Mi": Mi, "lo_c": lo_c, "hi_c": hi_c,
            "lo_f": lo_f, "cut_info": cut_info}


def _violation(prob: MIQP, v: np.ndarray) -> float:
    """The largest constraint violation of the full point ``v`` in ``prob``."""
    return max(prob.residuals(v).values())


def _feasible(prob: MIQP, v: np.ndarray, tol: float = 1e-6) -> bool:
    """Whether the full point ``v`` satisfies ``prob`` to ``tol`` (scaled by its size)."""
    return _violation(prob, v) <= tol * max(1.0, float(np.abs(v).max()))


#: A start whose cost becomes the cutoff must satisfy the paper's model to this absolute
#: tolerance (SCIP's points hold rows to 1e-8, HiGHS's QP points to 1e-7) ...
CUTOFF_FEAS_TOL = 1e-6
#: ... and the cutoff is its cost plus this relative slack (a hundred times the 1e-6 gap the
#: solves are run to, so a start that is infeasible by rounding cannot push U below the optimum).
CUTOFF_SLACK = 1e-4


def _cutoff_applies(opts: dict[str, Any]) -> bool:
    """Whether the options derive LP bounds, which the cutoff would tighten."""
    return bool(opts["cutoff"]) and opts["bounds"] == "lp" and opts["bound_rounds"] > 0


def _polish_and_cutoff(system: SDLCS, task: Task, m: Any, pre: dict[str, np.ndarray], blk: dict[str, Any],
                       lay: dict[str, Any], P: sp.csc_matrix, integer: np.ndarray, start: np.ndarray,
                       opts: dict[str, Any]) -> tuple[np.ndarray | None, Cutoff | None, dict[str, Any]]:
    """Check a full start against the paper's feasible set, polish its modes, and turn its
    cost into an objective cutoff for the LP bounds (module docstring)."""
    info: dict[str, Any] = {}
    base = _assemble(system, task, m, blk, lay, trivial_bounds(system, task, m, pre),
                     {**opts, "big_m": "tight", "cuts": None, "fix_modes": False})
    ref = MIQP(P=P, q=np.zeros(blk["n"]), c=0.0, A_eq=blk["dyn"], b_eq=blk["dyn_rhs"], A_in=base["A_in"],
               b_in=base["b_in"], lb=base["lb"], ub=base["ub"], integer=integer, layout=lay)
    if not _feasible(ref, start):
        info["start"] = "infeasible"
        return None, None, info
    v, cost = start, ref.objective(start)
    info["start_cost"] = float(cost)
    if opts["polish"]:
        t0 = time.perf_counter()
        zs = start[lay["z"].slice].reshape(task.N, system.nc)
        qp = fixed_mode_qp(ref, opts["polish_qp"])
        pv, pcost, n_qp = polish_modes(ref, zs, qp=qp)
        if pv is not None:
            # the point SCIP starts from: HiGHS's at the polished modes (see POLISH_QP)
            pv, pcost = qp.start_point(ref.lb[qp._x0idx], pv[lay["z"].slice], pv, pcost)
        if pv is not None and pcost < cost and _feasible(ref, pv):
            v, cost = pv, pcost
        info.update(polished_cost=float(cost), polish_qps=n_qp, polish_time=time.perf_counter() - t0,
                    polish_qp=type(qp).__name__, **({"polish_counts": dict(qp.counts)} if hasattr(qp, "counts") else {}))
    cutoff = None
    if _cutoff_applies(opts):
        if _violation(ref, v) > CUTOFF_FEAS_TOL:
            info["cutoff_skipped"] = f"the start is not feasible to {CUTOFF_FEAS_TOL:g}"
        elif not is_diagonal(P):
            info["cutoff_skipped"] = "the cost is not diagonal"
        else:
            # (rounded up on a power-of-two grid: the cost's last bits depend on the BLAS kernel)
            U = float(snap_outward(float(cost) + CUTOFF_SLACK * max(abs(float(cost)), 1e-6), up=True))
            cutoff = Cutoff(diag=np.asarray(P.diagonal(), float), value=U, ref=np.asarray(v, float))
            info["cutoff"] = U
    return v, cutoff, info


def _refine(system: SDLCS, task: Task, stochastic: bool, method: str, options: dict[str, Any],
            v: np.ndarray, margins: Margins | None = None) -> MIQP | None:
    """:attr:`MIQP.refine`: the same model compiled with the feasible point ``v`` as its start
    (polished, and its cost as the cutoff of the LP bounds); None if ``v`` is not usable."""
    c = _build(system, task, stochastic, method, **{**options, "start": np.asarray(v, float)}, margins=margins)
    if c.problem.start is None or not np.all(np.isfinite(c.problem.start)):
        return None
    c.problem.meta["refined"] = c.info["start"]
    return c.problem


def _build(system: SDLCS, task: Task, stochastic: bool, method: str, *, margins: Margins | None = None,
           **options: Any) -> Compiled:
    t0 = time.perf_counter()
    opts = resolve_options(**options)
    m = prepare(system, task, stochastic=stochastic) if margins is None else margins
    pre = precheck(system, task, m)
    N, nx, nc = task.N, system.nx, system.nc
    lay = layout(system, N)
    blk = linear_blocks(system, N, lay)
    n = blk["n"]
    K = N * nc
    P = _objective(task, N, nx, K)
    sz = lay["z"].slice
    integer = np.zeros(n, bool)
    integer[sz] = True
    start, start_label = _start_vector(opts["start"], n, lay, N, nc)
    t_fixed = time.perf_counter()

    cutoff, start_info = None, {}
    if start is not None and np.all(np.isfinite(start)) and (opts["polish"] or _cutoff_applies(opts)):
        better, cutoff, start_info = _polish_and_cutoff(system, task, m, pre, blk, lay, P, integer, start, opts)
        if better is not None and better is not start:
            start, start_label = better, f"{start_label} (polished)"
    t_polish = time.perf_counter()

    need_bounds = opts["big_m"] == "tight" or opts["fix_modes"] or opts["cuts"] is not None
    bnd = (_derive_bounds(system, task, m, pre, opts, cutoff) if need_bounds
           else trivial_bounds(system, task, m, pre))
    if not opts["fix_modes"]:
        # bounds may still be used for the M's, but every mode stays allowed
        bnd = ModeBounds(bnd.method, bnd.lam_hi, bnd.y_hi_free, np.ones((N, nc), bool), np.ones((N, nc), bool),
                         bnd.x_lo, bnd.x_hi, bnd.n_lp, bnd.time)
    t_bounds = time.perf_counter()

    asm = _assemble(system, task, m, blk, lay, bnd, opts)
    A_in, b_in, names, lb, ub = asm["A_in"], asm["b_in"], asm["names"], asm["lb"], asm["ub"]
    Mi, lo_c, lo_f, hi_c = asm["Mi"], asm["lo_c"], asm["lo_f"], asm["hi_c"]
    cut_info = asm["cut_info"]
    Y, L, h = blk["Y"], blk["L"], blk["h"]

    priority = None
    if opts["priorities"]:
        priority = np.zeros(n, dtype=int)
        priority[sz] = np.repeat(N - np.arange(N), nc)       # earlier steps branch first

    indicators = None
    if opts["indicators"]:
        zcols = lay["z"].offset + np.arange(K)
        Yr = Y.tocsr()
        A_ind = sp.vstack([L, -Yr, Yr], format="csr")
        b_ind = np.concatenate([np.zeros(K), h - lo_f, hi_c - h])
        var = np.concatenate([zcols, zcols, zcols])
        val = np.concatenate([np.zeros(K, int), np.zeros(K, int), np.ones(K, int)])
        A_lin = sp.vstack([-Yr, Yr], format="csr")
        b_lin = np.concatenate([h - lo_c, Mi - h])
        indicators = Indicators(var=var, value=val, A=A_ind, b=b_ind, replaces=np.arange(3 * K), A_lin=A_lin,
                                b_lin=b_lin)

    if start is not None:
        zs = start[sz]
        if np.all(np.isfinite(start)):
            probe = MIQP(P=P, q=np.zeros(n), c=0.0, A_eq=blk["dyn"], b_eq=blk["dyn_rhs"], A_in=A_in, b_in=b_in,
                         lb=lb, ub=ub, integer=integer, layout=lay)
            if not _feasible(probe, start):
                start = np.full(n, np.nan)
                start[sz] = np.round(zs)
                start_label = f"{start_label} (modes only: infeasible here)"
        conflict = np.isfinite(start[sz]) & ((start[sz] < lb[sz] - 0.5) | (start[sz] > ub[sz] + 0.5))
        if conflict.any():
            start = None
            start_label = "dropped (its modes conflict with fixed modes)"

    refine = None
    if opts["start"] is None and _cutoff_applies(opts):
        refine = functools.partial(_refine, system, task, stochastic, method,
                                   {k: v for k, v in options.items() if k != "start"}, margins=margins)
    guess = None
    if opts["rollout"]:
        open_band = hi_c >= lo_c                   # contact is possible at all
        guess = RolloutGuess(system, np.where(open_band, (hi_c + lo_f) / 2.0, -np.inf).reshape(N, nc),
                             np.where(open_band, np.maximum((lo_c + hi_c) / 2.0, 0.0), 0.0).reshape(N, nc),
                             candidates=opts["rollout_candidates"])
    prob = MIQP(P=P, q=np.zeros(n), c=0.0, A_eq=blk["dyn"], b_eq=blk["dyn_rhs"], A_in=A_in, b_in=b_in,
                lb=lb, ub=ub, integer=integer, layout=lay, row_names_in=names, priority=priority, start=start,
                indicators=indicators, refine=refine, guess=guess,
                meta={"method": method, "big_m": opts["big_m"],
                      "strengthened": opts["big_m"] == "tight" and opts["bounds"] == "lp" and opts["cuts"] == "hull"})
    build = time.perf_counter() - t0
    recorded = {k: v for k, v in opts.items() if k != "start"}
    recorded["start"] = start_label
    recorded["formulation"] = options.get("formulation") or "default"
    info = {"precheck": pre, "bounds": bnd.summary(), "cuts": {k: v for k, v in cut_info.items()},
            "start": start_info,
            "build_breakdown": {"margins": t_fixed - t0, "start": t_polish - t_fixed, "bounds": t_bounds - t_polish,
                                "assembly": build - (t_bounds - t0)}}
    log.info("%s: %d variables (%d binary, %d fixed), %d equalities, %d inequalities, built in %.3f s",
             method, n, prob.n_integer, int((lb[sz] == ub[sz]).sum()), prob.A_eq.shape[0], prob.A_in.shape[0], build)
    return Compiled(method=method, kind="miqp", problem=prob, system=system, task=task, margins=m,
                    build_time=build, options=recorded, info=info)


#: How the compilers compute Σ and ψ: eq. (13) at λ_wc, or through a given mode sequence.
PROPAGATIONS = ("paper", "mode-aware")


def propagation_margins(system: SDLCS, task: Task, propagation: str, reference: Any,
                        closure: str = "linear") -> Margins | None:
    """The margins of ``propagation="mode-aware"`` for the modes and forces of ``reference``
    (docs/modeaware.md); None for the paper's propagation (the compiler's own eq. 13)."""
    if propagation not in PROPAGATIONS:
        raise TaskError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    if propagation == "paper":
        if reference is not None:
            raise TaskError('reference= is used only with propagation="mode-aware"')
        return None
    task.check_against(system)
    spread, other = mode_aware_spread(system, task, reference, closure)
    return prepare(system, task, spread=spread, other=other)


def _with_propagation(compiled: Compiled, propagation: str, reference: Any) -> Compiled:
    """Record the propagation (and where the reference modes came from) in the options."""
    if propagation == "paper":
        return compiled
    label = "plan" if hasattr(reference, "z") else "modes"
    sp = compiled.margins.spread
    info = {**compiled.info, "propagation": {"kind": propagation, "singular_steps": list(sp.singular),
                                             "reference": label, "closure": sp.closure}}
    return replace(compiled, options={**compiled.options, "propagation": propagation, "reference": label,
                                      "closure": sp.closure}, info=info)


def compile_miqpcc(system: SDLCS, task: Task, *, propagation: str = "paper", reference: Any = None,
                   closure: str = "linear", allocation: str = "uniform", start_is_joint_plan: bool = False,
                   **options: Any) -> Compiled:
    """Compile the chance-constrained MIQP of eq. (14).

    Parameters
    ----------
    system : SDLCS
    task : Task
    formulation : {"default", "paper"}
        A preset of the options below; "paper" is the formulation exactly as the paper
        writes it (one M, nothing added).  Explicit options override the preset.
    big_m : {"tight", "paper"}
        "tight": a valid M per row (from ``bounds``); "paper": one M for every row.
    bounds : {"lp", "interval", None}
        How the bounds are derived (module docstring).
    bound_rounds : int
        Rounds of LP-based bound tightening.
    fix_modes : bool
        Fix the modes that Lemma IV.1 or the bounds rule out.
    cuts : {"hull", None}
        Add the per-step convex-hull cuts of coupled contact blocks.
    indicators : bool
        Also give the mode rows as indicator constraints.
    priorities : bool
        Branch on earlier steps first.
    start : Plan, ndarray or None
        A MIP start (a full point or modes only).
    polish : bool
        Improve a full start by moving its mode switches (fixed-mode QPs,
        :func:`~sdlcs.solvers.modesearch.polish_modes`) before it serves.
    polish_qp : {"daqp", "highs"}
        The polish's QPs: the condensed problem on DAQP, HiGHS deciding what DAQP does not
        solve (default since round 8 of issue 18), or the sparse problem on HiGHS alone
        (:func:`~sdlcs.solvers.modesearch.fixed_mode_qp`).
    rollout : bool
        Give the backend the rollout heuristic (:mod:`~.rollout`) as the model's guess.
    rollout_candidates : sequence of str
        The heuristic's candidates, tried in turn (default all of
        :data:`~sdlcs.formulations.rollout.CANDIDATES`).
    propagation : {"paper", "mode-aware"}
        How Σ_x and ψ are computed: eq. (13) at λ_wc (default), or through the affine
        dynamics of the modes of ``reference`` with the parameter sensitivities at its
        forces (:func:`~sdlcs.model.propagation.propagate_mode_aware`, docs/modeaware.md).
        The fixed point with the binaries is :func:`sdlcs.control.modeaware.solve_mode_aware`.
    reference : Plan, (z, lam) or (z, lam, y), optional
        The mode sequence and forces of ``propagation="mode-aware"`` (and its gaps, for the
        one-sided closure).
    closure : {"linear", "eps-consistent", "exact"}
        With ``propagation="mode-aware"``: how the isolated contacts respond.  The default
        "linear" holds every contact in its planned mode (round 1's propagation); the others
        moment-match their one-sided response as the named replay sees it (a contact touched
        without force catches the samples that push into it; docs/modeaware.md, eq. MA-7).
    allocation : {"uniform", "joint"}
        How the state budget is split: the task's shares (the paper's uniform split), or
        jointly with the plan, each row's risk a decision (:mod:`~.allocation`; the model is
        built on the loosest margins, so its strengthening stays valid, and the start is never
        polished).
    start_is_joint_plan : bool
        With ``allocation="joint"``: ``start`` is the part before the allocation's columns of a
        feasible point of this joint model (as :func:`sdlcs.control.modeaware.solve_mode_aware`
        builds it), so its cost may serve as the cutoff of the bound LPs.  Otherwise a start
        gives no cutoff: a point of the loosest model alone may be cheaper than every joint plan.

    Every option but ``propagation`` and ``allocation`` keeps the feasible set and the optimal objective of the
    paper's model.

    Raises
    ------
    InfeasibleTaskError
        From the Lemma IV.1 precheck, before any solver runs.
    TaskError
        An unknown option or value.
    """
    if propagation == "paper" and closure != "linear":
        raise TaskError('closure= is used only with propagation="mode-aware"')
    if allocation not in ALLOCATIONS:
        raise TaskError(f"allocation must be one of {ALLOCATIONS}, got {allocation!r}")
    margins = propagation_margins(system, task, propagation, reference, closure)
    if allocation == "uniform":
        return _with_propagation(_build(system, task, True, "miqpcc", margins=margins, **options), propagation,
                                 reference)
    t0 = time.perf_counter()
    m = margins if margins is not None else prepare(system, task)
    loose = loosest_margins(m, joint_budget(task, m).state)
    # a start that is a joint plan may give its cost as the cutoff of the bound LPs: the joint plans are plans of
    # the loosest model, so bounds valid for its plans below that cost stay valid for every joint plan that could
    # beat it.  It is not polished here, since a point of the loosest model may be cheaper than any joint plan.
    cut = bool(start_is_joint_plan) and options.get("start") is not None and options.get("cutoff", True)
    c = _build(system, task, True, "miqpcc", margins=loose, **{**options, "polish": False, "cutoff": cut})
    c = add_joint_allocation(c, m)
    return _with_propagation(replace(c, build_time=time.perf_counter() - t0), propagation, reference)


def compile_deterministic(system: SDLCS, task: Task, **options: Any) -> Compiled:
    """Compile the deterministic twin: eq. (14) with Σ = 0 and ψ = 0 (only the ε-relaxation).

    Takes the options of :func:`compile_miqpcc`.
    """
    return _build(system, task, False, "deterministic", **options)
