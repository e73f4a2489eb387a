"""SCIP through PySCIPOpt: the default MIQP backend (Apache-2.0, binaries in the wheel).

SCIP's objective must be linear, so the convex quadratic part goes into epigraph
variables: one ``t_j >= ½ P_jj v_j²`` per variable when P is diagonal (tighter outer
approximation), else one ``t >= ½ v'Pv``.  These rows are convex exactly when P is positive
semidefinite (:func:`convex_objective`), and on the default (strengthened) formulation SCIP
is then told so (:data:`CONVEX_PARAMS`):
its separator linearizes a violated row by a tangent, which is a valid cut everywhere, where
it would otherwise branch spatially on the continuous v_j (``examples/block_wall.toml``: 3-5
nodes instead of 28 841-178 000).

The model is handed to SCIP as CPLEX-LP text that SCIP's own (C) reader parses: at these
sizes that is 3-5 times faster than adding the rows one by one through the Python API.
Indicator constraints (:class:`~sdlcs.solvers.miqp.Indicators`) are used when the problem
carries them and ``settings.options`` does not set ``sdlcs/indicators`` to False.

Parameters
----------
:data:`DEFAULT_PARAMS` are the SCIP parameters this backend sets on top of SCIP's own
defaults; they were chosen by ``benchmarks/solve_times.py`` (``docs/solve_speed.md``):
the NLP-based primal heuristics (subnlp, mpec, nlpdiving) and undercover (which linearizes
nonconvex constraints by fixing variables) cost more than they find on these convex MIQPs,
and SCIP's own restarts repeat the root work.  On a problem with the strengthened rows
(:data:`STRENGTHENED_PARAMS`) the root's separation also stops after 3 rounds without
progress in the bound instead of 10, and SCIP's aggregation separator is off: the model
already has the cuts that SCIP would search for; on the paper's formulation the stall
setting makes the dual manipulators at Δ = 0.2 time out (2.7 s -> > 60 s), so neither is
applied there (``benchmarks/scip_params.py``).  ``settings.options`` overrides any of them.

Rollout heuristic
-----------------
A problem that offers :attr:`~sdlcs.solvers.miqp.MIQP.guess` (the default MIQPCC and
deterministic models: :class:`~sdlcs.formulations.rollout.RolloutGuess`) gets a SCIP primal
heuristic, ``sdlcs_rollout``: after the LP loop of a node, while the model has no feasible
point, the LP solution goes to ``prob.guess``, which rolls the mean LCS out under its inputs
(then under none), fixes the modes it reads off the gaps and solves that mode sequence's QP;
SCIP tries the point.  It runs before enforcement because on the narrow models where it
matters (exact-contact windows) SCIP's LP points violate the objective's epigraph rows by a
hair, enforcement branches on a continuous variable, and the heuristics after a node never
run.  At most :data:`ROLLOUT_TRIES` calls per model (``settings.options["sdlcs/rollout_tries"]``;
0: off); the result's ``info["rollout"]`` gives the calls, the points SCIP rejected and which
input's point it took.

Seeds
-----
``settings.seed`` selects one of SCIP's runs (:func:`seed_params`): seed 0 is SCIP's own
default; another seed also permutes the rows and columns and seeds the LP solver.  The tree
(and so the time) can differ several-fold between seeds; ``benchmarks/solve_times.py``
reports the distribution.

Restart
-------
When the problem offers :attr:`~sdlcs.solvers.miqp.MIQP.refine` (the default MIQPCC and
deterministic formulations without a MIP start do), the solve first stops after the root node.
If the root found no feasible point, the search itself runs on until its first incumbent,
for at most :data:`SEARCH_NODES` nodes in all (the root included); if it finds none there, the roots of
:data:`RACE_ROOTS` other seeds are tried for one (racing ramp-up: their heuristics start from
other LP solutions; they keep SCIP's aggregation separator, :data:`RACE_PARAMS`), and last the search is run on until its first incumbent.  If the relative gap between that point's cost and the
root's bound is above :data:`RESTART_GAP` (the bound proves less than a tenth of the cost:
the relaxation is weak), the point is polished by mode moves and the
problem re-compiled with it as the start and its cost as an objective cutoff of the bound
LPs (:mod:`sdlcs.formulations.miqpcc`), and that problem is solved.  Otherwise the same
SCIP run simply continues, so a problem that the root nearly closes pays nothing; with a
point in hand it continues without SCIP's large-neighbourhood heuristics
(:data:`CONTINUE_HEURISTICS`, ``settings.options["sdlcs/continue_heuristics"]``).  The
restart keeps the optimum: the cutoff removes only plans worse than a known one, so the
refined problem's bound is valid for the original.  The refined solve runs with the same
parameters as the first, except SCIP's primal heuristics (:data:`REFINED_HEURISTICS`, off:
the polished start is the point to beat and the solve is there to prove it;
``settings.options["sdlcs/refined_heuristics"]`` one of "off", "fast", "default",
"aggressive", SCIP's emphasis settings), and ``settings.options["sdlcs/refined_params"]`` (a dict, default
:data:`REFINED_PARAMS`: none) on top of all of them, the user's other options included.  ``settings.options["sdlcs/restart_gap"]``
sets the threshold (None: never restart), ``settings.options["sdlcs/search_nodes"]`` the
nodes of the first short search, the root included (0: none, the racing roots come first;
a user's node limit below it can end the solve there without a plan) and
``settings.options["sdlcs/race_roots"]`` the number of racing roots (0: none).  The refined
search has an LP-iteration budget (:data:`REFINED_LP_BUDGET` per row and column,
``settings.options["sdlcs/refined_lp_budget"]``, 0: none): a search that spends it is
interrupted and started again under the next seed from its best point, with twice the
budget, so that a heavy-tailed tree at one seed costs one budget, not the tree.  If the
refined solve returns no point, or no time is left, the original search continues; the
reported bound is the best of the root's and the refined searches'.  Measured in
``docs/solve_speed.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import tempfile
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import SolverError
from sdlcs.solvers.miqp import MIQP, drop_negligible_terms, is_diagonal
from sdlcs.solvers.base import (SolverResult, SolverSettings, Termination, relative_gap, solver_output,
                                solver_parameters)

__all__ = ["ScipBackend", "DEFAULT_PARAMS", "STRENGTHENED_PARAMS", "CONVEX_PARAMS", "REFINED_PARAMS",
           "REFINED_HEURISTICS", "HEURISTIC_SETTINGS", "RACE_PARAMS",
           "ROLLOUT_TRIES", "REFINED_LP_BUDGET",
           "RESTART_GAP",
           "SEARCH_NODES", "RACE_ROOTS", "seed_params",
           "convex_objective", "branching_counts"]

log = logging.getLogger(__name__)

#: SCIP parameters set by default (see the module docstring); ``settings.options`` wins.
DEFAULT_PARAMS: dict[str, Any] = {
    "heuristics/subnlp/freq": -1,
    "heuristics/mpec/freq": -1,
    "heuristics/nlpdiving/freq": -1,
    "heuristics/undercover/freq": -1,
    "presolving/maxrestarts": 0,
}

#: Set on top of :data:`DEFAULT_PARAMS` for a problem that carries the strengthened rows
#: (``MIQP.meta["strengthened"]``: LP-derived big-M, bounds and hull cuts): fewer stalled root
#: separation rounds, and no aggregation separator.  The paper's formulation needs SCIP's own
#: cuts and keeps SCIP's 10 rounds and the separator.
#:
#: The aggregation separator (c-MIR, flow cover and knapsack cover cuts from aggregated rows)
#: spent most of the root and of the restart's refined solve for cuts that the strengthened
#: rows already imply: on the sliding box its root took 0.13-0.20 s without it against
#: 0.33-0.63 s with it, for a bound of 24.89 against 25.02 (Δ = 0.5, seeds 0-1, scratch runs of
#: one root node), and on the dual manipulators at Δ = 0.5, seed 0, it took 0.85 of the
#: refined solve's 1.52 s.  Off in the first and the refined solve since round 5 of issue 18
#: (off in the refined solve alone in round 4); the racing roots keep it (:data:`RACE_PARAMS`).
#: Some trees grow, but the waits fall on the box and the cartpole, and the dual is unchanged
#: (``python benchmarks/solve_times.py --variants default,default-aggregation``,
#: docs/solve_speed.md).
STRENGTHENED_PARAMS: dict[str, Any] = {
    "separating/maxstallroundsroot": 3,
    "separating/aggregation/freq": -1,
}

#: Set whenever the objective's Hessian is positive semidefinite (every MIQP of
#: :mod:`sdlcs.formulations`; checked by :func:`convex_objective`).  The epigraph rows
#: ``-t_j + ½ P_jj v_j² <= 0`` (or ``-t + ½ v'Pv <= 0``) are the only nonlinear constraints
#: of the model (indicators have their own handler), and they are convex exactly then, so
#: SCIP's ``assumeconvex`` ("assume that any constraint in the presolved problem is convex";
#: presolve only fixes and substitutes variables affinely, which keeps convexity) is true of
#: the model, not an approximation.  SCIP's convex nonlinear handler then takes every row,
#: adds tangent cuts at five points to the first LP and separates a violated row by its
#: tangent, a globally valid cut.  Without it SCIP also enforces violated rows by branching
#: *spatially* on the continuous v_j (the external branchings of its statistics): on
#: ``examples/block_wall.toml`` (objective 0.21) 16 301 branchings on continuous variables
#: against 3 on binaries, 28 841-178 000 nodes and no proof of the 1e-6 gap, against 3-5
#: nodes with it (``docs/solve_speed.md``, the harness's ``default-convex`` variant).
#:
#: With the convexity assumed, RENS's sub-MIP can grow a tree of slow nodes: on the dual
#: manipulators at Δ = 0.5, seed 0, the root spent the whole 60 s in it with SCIP's limit of
#: 5000 sub-MIP nodes (23 s with 500, 0.85 s with 100; the plan then came after 36 nodes), so
#: the sub-MIP is capped at 100 nodes with it.
#:
#: Set on the strengthened models only (``MIQP.meta["strengthened"]``, the default
#: formulation, where it was measured over the whole harness).  On a weaker formulation it
#: did not stop the external branchings and cost more than it saved: the dual manipulators at
#: Δ = 0.3 with the paper's formulation, tight M and interval bounds took 6059 nodes and 106 s
#: with it against 1178 nodes and 11 s without (seed 0).
CONVEX_PARAMS: dict[str, Any] = {
    "constraints/nonlinear/assumeconvex": True,
    "heuristics/rens/maxnodes": 100,
}


def convex_objective(P: sp.spmatrix) -> bool:
    """Whether the objective ½ v'Pv of eq. (14) is convex, i.e. P positive semidefinite.

    Parameters
    ----------
    P : scipy.sparse matrix, shape (n, n)
        The Hessian (symmetrized here).

    Returns
    -------
    bool
        True without a quadratic term; for a diagonal P, whether every entry is >= 0;
        otherwise whether the smallest eigenvalue of the block of the rows and columns that P
        touches is >= -1e-10 times its largest entry in magnitude (rounding in a PSD P; a
        tangent cut of so slightly nonconvex a row errs by far less than the 1e-6 gap).
    """
    P = sp.csc_matrix(P)
    if P.nnz == 0:
        return True
    if is_diagonal(P):
        return bool(np.all(P.diagonal() >= 0.0))
    used = np.union1d(np.nonzero(np.diff(P.indptr))[0], P.indices)
    Pd = P[used][:, used].toarray()
    Pd = 0.5 * (Pd + Pd.T)
    scale = float(np.abs(Pd).max())
    return bool(np.linalg.eigvalsh(Pd).min() >= -1e-10 * scale)


def seed_params(seed: int) -> dict[str, Any]:
    """The SCIP parameters of ``SolverSettings.seed``: seed 0 is SCIP's own default run; any
    other seed shifts SCIP's random seeds, permutes the order of the constraints and the
    variables (``randomization/permutationseed``) and seeds SoPlex (``randomization/lpseed``),
    which is how SCIP's own performance-variability experiments draw a run."""
    s = int(seed) % 2**31
    if s == 0:
        return {"randomization/randomseedshift": 0}
    return {"randomization/randomseedshift": s, "randomization/permutationseed": s, "randomization/lpseed": s,
            "randomization/permuteconss": True, "randomization/permutevars": True}


#: Roots of other seeds tried when the root finds no feasible point (module docstring).  A
#: root that finds none mostly ends early (medians 0.05-0.5 s by case on the dual
#: manipulators, against 0.4-0.8 s for one that finds a point), so trying more costs little.  On the dual's seven cases over
#: seeds 0-9, 3 of 70 had no point after the first root and two others, and each found one
#: at the fourth or fifth root (docs/solve_speed.md); without one, the search that follows ran
#: 12 000-15 000 nodes into the 60 s limit.
RACE_ROOTS = 5

#: Nodes in all (the root included) that the search itself gets for its first incumbent,
#: when the root found none, before the racing roots (module docstring).  Where the search
#: finds one it does so early: on the sliding box at node 2 (1 ms), on the dual manipulators
#: at nodes 7-17 (0.05-0.2 s); where it does not, it runs thousands of nodes without one (the
#: dual's twin: 0.10-0.12 s for these 30 nodes).  A racing root costs 0.2-0.6 s on the box
#: and finds nothing that the restart rule uses there (the box's gap is below
#: :data:`RESTART_GAP`), so racing first spent 0.5-1.5 s of the box's worst waits on nothing
#: (``python benchmarks/solve_times.py --variants default,default-search``, docs/solve_speed.md).
SEARCH_NODES = 30

#: SCIP parameters of the restart's refined solve alone (module docstring): none by default.
#: ``settings.options["sdlcs/refined_params"]`` sets them, on top of every other parameter,
#: the user's options included (the more specific setting wins).  Round 4 of issue 18 turned
#: the aggregation separator off here; round 5 turned it off in the first and the refined solve
#: of a strengthened model (:data:`STRENGTHENED_PARAMS`; the racing roots keep it).  The round-4 behaviour is
#: ``options={"separating/aggregation/freq": 10, "sdlcs/refined_params":
#: {"separating/aggregation/freq": -1}}`` (the harness's ``default-aggregation`` variant).
REFINED_PARAMS: dict[str, Any] = {}

#: SCIP's primal heuristics in the restart's refined solve (SCIP's emphasis setting, applied
#: before every parameter of the solve, so a user's ``heuristics/...`` option still wins):
#: off.  The refined problem starts from the polished point, whose cost is also its
#: objective cutoff: on the dual manipulators that point is the optimum or within 5 % of it
#: (15 % at one seed of N = 30; ``benchmarks/results/polish_ends.json``), the tree finds the
#: rest through its LP solutions, and SCIP's heuristics cost more of the refined solve than they
#: find (round 7 of issue 18, docs/solve_speed.md, also from an unpolished start).
REFINED_HEURISTICS = "off"

#: SCIP's large-neighbourhood heuristics: each solves a sub-MIP around the incumbent or the LP
#: solution, so on a tree of hundreds of nodes they cost much of the search.
LNS_HEURISTICS = ("alns", "crossover", "dins", "gins", "localbranching", "lpface", "mutation", "proximity",
                  "rens", "rins", "trustregion")

#: SCIP's primal heuristics when the root's point was good enough not to restart and the same
#: search continues (``settings.options["sdlcs/continue_heuristics"]``): "no-lns" turns
#: :data:`LNS_HEURISTICS` off for the rest of the search and keeps the others (rounding,
#: diving); "off" and "default" are SCIP's emphasis settings.  Only a search that has an
#: incumbent after the root is changed.  On the sliding box at N = 40 the LNS heuristics found
#: nothing after the root's point; without them the same trees take 0.83x in the median and
#: 0.77x at the worst seed (round 9 of issue 18, docs/solve_speed.md).  "off" shortened the
#: medians further but grew some seeds' trees several-fold.
CONTINUE_HEURISTICS = "no-lns"

#: The values of ``settings.options["sdlcs/continue_heuristics"]``.
CONTINUE_SETTINGS = ("no-lns", "off", "default")

#: The values of ``settings.options["sdlcs/refined_heuristics"]``: SCIP's emphasis settings.
HEURISTIC_SETTINGS = ("off", "fast", "default", "aggressive")

#: SCIP parameters of the racing roots, on top of the others (the user's options win): SCIP's
#: aggregation separator at SCIP 10's default frequency, 10.  A racing root is there to find a feasible
#: point where the seed's own root and first nodes found none, and its cuts move the LP
#: solutions that the heuristics start from: on the dual manipulators with exact contact
#: (the shrinking-horizon controller's first window, Δ = 0.1, seed 0) no root and no node of
#: 60 s found a point without the separator, and the root of the second racing seed with it
#: did (docs/solve_speed.md, round 5; with other last bits of the compile neither finds one at
#: that seed, so this restores round 4's diversity, it does not cure that case).
RACE_PARAMS: dict[str, Any] = {"separating/aggregation/freq": 10}

#: The LP-iteration budget of the restart's refined solve, per row and column of the refined
#: model (``settings.options["sdlcs/refined_lp_budget"]``; 0: one search without a budget).  A
#: search that spends it is interrupted and the refined solve starts again under the next
#: seed (:func:`_race_seed`) from the best point so far, with twice the budget, until a search
#: ends within its budget or the time is up.  The refined tree has a heavy tail over seeds: on
#: the dual manipulators (table, N = 30 and 40, seeds 0-9) 66 of 70 solves take 2-10 LP
#: iterations per row and column in all (the first model's root included) and 6-35 nodes, and
#: four take 118-8171 nodes and 184-1479 iterations per row and column; 16 (1.6 times the
#: most of the 66) interrupted only those four, and their waits fell from 5.7-53 s to
#: 2.3-4.8 s, against 2.5-6.7 s with 32 and 3.1-6.7 s with 64 (round 11 of issue 18,
#: docs/solve_speed.md).
REFINED_LP_BUDGET = 16

#: Restart when the root node's relative gap exceeds this (module docstring).
RESTART_GAP = 0.9


#: Most calls of the rollout heuristic (:attr:`~sdlcs.solvers.miqp.MIQP.guess`) per SCIP
#: model, at the nodes (root first) whose LP is solved while the model has no incumbent.
#: ``settings.options["sdlcs/rollout_tries"]``; 0 turns the heuristic off.
ROLLOUT_TRIES = 10


def _restart_threshold(settings: SolverSettings) -> float | None:
    """``settings.options["sdlcs/restart_gap"]`` (default :data:`RESTART_GAP`), checked."""
    raw = settings.options.get("sdlcs/restart_gap", RESTART_GAP)
    if raw is None:
        return None
    try:
        value = float(raw)
    except (TypeError, ValueError):
        value = float("nan")
    if not np.isfinite(value) or value < 0:
        raise SolverError(f"option sdlcs/restart_gap must be None (never restart) or a finite relative gap >= 0, "
                          f"got {raw!r}")
    return value


def _count_option(settings: SolverSettings, name: str, default: int, zero: str) -> int:
    """The integer option ``sdlcs/<name>`` of ``settings.options`` (default ``default``), checked."""
    raw = settings.options.get(f"sdlcs/{name}", default)
    if isinstance(raw, bool) or not isinstance(raw, (int, np.integer)) or raw < 0:
        raise SolverError(f"option sdlcs/{name} must be an integer >= 0 (0: {zero}), got {raw!r}")
    return int(raw)


def _refined_lp_budget(settings: SolverSettings) -> int:
    """``settings.options["sdlcs/refined_lp_budget"]`` (default :data:`REFINED_LP_BUDGET`), checked."""
    return _count_option(settings, "refined_lp_budget", REFINED_LP_BUDGET, "no budget")


def _race_roots(settings: SolverSettings) -> int:
    """``settings.options["sdlcs/race_roots"]`` (default :data:`RACE_ROOTS`), checked."""
    return _count_option(settings, "race_roots", RACE_ROOTS, "no racing roots")


def _refined_params(settings: SolverSettings) -> dict[str, Any]:
    """``settings.options["sdlcs/refined_params"]`` (default :data:`REFINED_PARAMS`), checked."""
    raw = settings.options.get("sdlcs/refined_params", REFINED_PARAMS)
    if not isinstance(raw, dict) or not all(isinstance(k, str) for k in raw):
        raise SolverError(f"option sdlcs/refined_params must be a dict of SCIP parameter names to values "
                          f"(the refined solve's parameters; {{}}: none), got {raw!r}")
    limits = sorted(k for k in raw if k.startswith("limits/"))
    if limits:
        raise SolverError(f"option sdlcs/refined_params: {', '.join(limits)} cannot be set for the refined solve "
                          "alone (it would replace the time left of the whole solve); set limits with "
                          "SolverSettings.time_limit or the options of the whole solve")
    return dict(raw)


def _choice_option(settings: SolverSettings, name: str, default: str, allowed: tuple[str, ...], what: str) -> str:
    """The option ``sdlcs/<name>`` of ``settings.options`` (default ``default``), one of ``allowed``."""
    raw = settings.options.get(f"sdlcs/{name}", default)
    if raw not in allowed:
        raise SolverError(f"option sdlcs/{name} must be one of {', '.join(allowed)} ({what}), got {raw!r}")
    return str(raw)


def _refined_heuristics(settings: SolverSettings) -> str:
    """``settings.options["sdlcs/refined_heuristics"]`` (default :data:`REFINED_HEURISTICS`), checked."""
    return _choice_option(settings, "refined_heuristics", REFINED_HEURISTICS, HEURISTIC_SETTINGS,
                          "SCIP's primal heuristics in the restart's refined solve")


def _continue_heuristics(settings: SolverSettings) -> str:
    """``settings.options["sdlcs/continue_heuristics"]`` (default :data:`CONTINUE_HEURISTICS`), checked."""
    return _choice_option(settings, "continue_heuristics", CONTINUE_HEURISTICS, CONTINUE_SETTINGS,
                          "SCIP's primal heuristics when the search continues after the root")


def _check_refined_params(model: Any, settings: SolverSettings) -> None:
    """Raise a clear :class:`SolverError` now, before any solve, if SCIP rejects a name or a
    value of the refined solve's parameters (they are first set after the root otherwise).
    Each is set on ``model`` and set back."""
    for k, val in _refined_params(settings).items():
        try:
            with solver_output(settings.verbose, "SCIP"):
                old = model.getParam(k)
                model.setParam(k, val)
                model.setParam(k, old)
        except Exception as exc:  # PySCIPOpt raises KeyError / ValueError / plain Exceptions
            raise SolverError(f"option sdlcs/refined_params: SCIP rejected {k!r} = {val!r} "
                              f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                              "check the names and ranges against SCIP's parameter list") from None


def _search_nodes(settings: SolverSettings) -> int:
    """``settings.options["sdlcs/search_nodes"]`` (default :data:`SEARCH_NODES`), checked."""
    return _count_option(settings, "search_nodes", SEARCH_NODES, "the racing roots come first")


def branching_counts(model: Any) -> dict[str, int]:
    """Branchings of a solved SCIP model, summed over its branching rules: ``"lp"`` on
    fractional binaries of the LP solution, ``"external"`` on the candidates of constraint
    handlers (the nonlinear handler's spatial branching on continuous variables of the
    epigraph rows) and ``"pseudo"`` on pseudo solutions.  Read from SCIP's statistics
    (about a millisecond); the harness asks for it with ``options["sdlcs/statistics"]``."""
    fd, path = tempfile.mkstemp(suffix=".txt", prefix="sdlcs_stats_")
    os.close(fd)
    try:
        model.writeStatistics(path)
        with open(path, encoding="utf-8", errors="replace") as f:
            lines = f.read().splitlines()
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass
    out = {"lp": 0, "external": 0, "pseudo": 0}
    head = next((i for i, ln in enumerate(lines) if ln.startswith("Branching Rules")), None)
    if head is None:
        return out
    cols = [c.strip() for c in lines[head].split(":", 1)[1].split()]
    where = {k: cols.index(c) for k, c in (("lp", "BranchLP"), ("external", "BranchExt"), ("pseudo", "BranchPS"))
             if c in cols}
    for ln in lines[head + 1:]:
        if not ln.startswith("  "):
            break
        vals = ln.split(":", 1)[1].split()
        for k, j in where.items():
            try:
                out[k] += int(float(vals[j]))
            except (IndexError, ValueError):
                pass
    return out


def _num(v: float) -> str:
    return repr(float(v))


def _rows_text(A: sp.csr_matrix, names: list[str], prefix: str, sense: str, rhs: np.ndarray) -> list[str]:
    A = sp.csr_matrix(A)
    A.sort_indices()
    out = []
    ind, dat, ptr = A.indices, A.data, A.indptr
    for r in range(A.shape[0]):
        lo, hi = ptr[r], ptr[r + 1]
        if lo == hi:
            if (sense == "=" and abs(rhs[r]) > 1e-9) or (sense == "<=" and rhs[r] < -1e-9):
                raise SolverError(f"row {prefix}{r} has no variables but an unsatisfiable right-hand side {rhs[r]}")
            continue
        terms = " ".join(f"{c:+.17g} {names[j]}" for j, c in zip(ind[lo:hi], dat[lo:hi]))
        out.append(f" {prefix}{r}: {terms} {sense} {_num(rhs[r])}")
    return out


@functools.lru_cache(maxsize=1)
def _scip_version() -> str:
    """SCIP and PySCIPOpt versions, read once per process (an empty ``Model`` costs about 1.5 ms,
    and every solve records the version)."""
    import pyscipopt

    m = pyscipopt.Model()
    return f"SCIP {m.version()} (PySCIPOpt {pyscipopt.__version__})"


class ScipBackend:
    """MIQP backend on SCIP (PySCIPOpt)."""

    name = "scip"
    kinds = ("miqp",)
    install_hint = "pip install pyscipopt  (it is a core dependency of sdlcs: reinstall with pip install sdlcs)"

    def available(self) -> bool:
        """Whether PySCIPOpt imports."""
        try:
            import pyscipopt  # noqa: F401
        except ImportError:
            return False
        return True

    def version(self) -> str:
        """SCIP and PySCIPOpt versions."""
        return _scip_version()

    def license_state(self) -> str:
        """Always "open source (Apache-2.0)"."""
        return "open source (Apache-2.0)"

    # ------------------------------------------------------------------ model
    def lp_text(self, prob: MIQP, use_indicators: bool = True) -> str:
        """The problem in CPLEX-LP format (variables ``v0..``, epigraph variables ``t0..``)."""
        n = prob.n
        names = [f"v{j}" for j in range(n)]
        P = sp.csc_matrix(prob.P)
        d = P.diagonal()
        diag = is_diagonal(P)
        obj_terms = [f"{prob.q[j]:+.17g} {names[j]}" for j in np.nonzero(prob.q)[0]]
        quad: list[str] = []
        extra_vars: list[str] = []
        if P.nnz:
            if diag:
                for j in np.nonzero(d)[0]:
                    obj_terms.append(f"+1 t{j}")
                    extra_vars.append(f"t{j}")
                    quad.append(f" epi{j}: -1 t{j} + [ {0.5 * d[j]:.17g} {names[j]} ^2 ] <= 0")
            else:
                coo = sp.triu(P).tocoo()
                qt = []
                for i, j, c in zip(coo.row, coo.col, coo.data):
                    coef = 0.5 * c if i == j else c
                    qt.append(f"{coef:+.17g} {names[i]} ^2" if i == j else f"{coef:+.17g} {names[i]} * {names[j]}")
                obj_terms.append("+1 t")
                extra_vars.append("t")
                quad.append(f" epi: -1 t + [ {' '.join(qt)} ] <= 0")
        if not obj_terms:
            obj_terms = ["0 v0"] if n else []
        lines = ["Minimize", " obj: " + " ".join(obj_terms), "Subject to"]
        lines += _rows_text(prob.A_eq, names, "eq", "=", prob.b_eq)
        ind = prob.indicators if use_indicators else None
        A_in, b_in = sp.csr_matrix(prob.A_in), prob.b_in
        if ind is not None:
            ind = ind.padded(n)
            keep = np.ones(A_in.shape[0], bool)
            keep[ind.replaces] = False
            A_in, b_in = A_in[keep], b_in[keep]
        lines += _rows_text(A_in, names, "in", "<=", b_in)
        if ind is not None:
            lines += _rows_text(ind.A_lin, names, "il", "<=", ind.b_lin)
            A = sp.csr_matrix(ind.A)
            A.sort_indices()
            for q in range(A.shape[0]):
                lo, hi = A.indptr[q], A.indptr[q + 1]
                terms = " ".join(f"{c:+.17g} {names[j]}" for j, c in zip(A.indices[lo:hi], A.data[lo:hi]))
                if not terms:
                    continue
                lines.append(f" ind{q}: {names[int(ind.var[q])]} = {int(ind.value[q])} -> {terms} <= {_num(ind.b[q])}")
        lines += quad
        lines.append("Bounds")
        lb, ub = prob.lb, prob.ub
        for j in range(n):
            lo, hi = lb[j], ub[j]
            if np.isfinite(lo) and np.isfinite(hi):
                lines.append(f" {_num(lo)} <= {names[j]} <= {_num(hi)}")
            elif np.isfinite(lo):
                lines.append(f" {names[j]} >= {_num(lo)}")
            elif np.isfinite(hi):
                lines.append(f" -inf <= {names[j]} <= {_num(hi)}")
            else:
                lines.append(f" {names[j]} free")
        for t in extra_vars:
            lines.append(f" {t} >= 0")
        ints = np.nonzero(prob.integer)[0]
        binary = [j for j in ints if lb[j] >= 0 and ub[j] <= 1]
        general = [j for j in ints if not (lb[j] >= 0 and ub[j] <= 1)]
        if binary:
            lines.append("Binaries")
            lines.append(" " + " ".join(names[j] for j in binary))
        if general:
            lines.append("Generals")
            lines.append(" " + " ".join(names[j] for j in general))
        lines.append("End")
        return "\n".join(lines) + "\n"

    def build(self, prob: MIQP, settings: SolverSettings) -> tuple[Any, list[Any]]:
        """Translate ``prob`` into a ``pyscipopt.Model``; returns the model and its variables."""
        import pyscipopt as scip

        options = solver_parameters(settings.options)
        use_ind = bool(options.pop("sdlcs/indicators", True))
        model = scip.Model("sdlcs")
        if not settings.verbose:
            model.hideOutput()
        # terms that no point within this solve's bounds can make count (7e-11 big-M's beside
        # coefficients of order one) leave SoPlex's LP ill-conditioned: dropped, as a relaxation
        A_in, b_in, dropped = drop_negligible_terms(prob.A_in, prob.b_in, prob.lb, prob.ub)
        if dropped["dropped"]:
            log.debug("SCIP model: %d negligible terms dropped (rows relaxed by at most %.2g)",
                      dropped["dropped"], dropped["max_relaxation"])
            prob = dataclasses.replace(prob, A_in=A_in, b_in=b_in)
        model.data = {"negligible_terms": dropped}
        text = self.lp_text(prob, use_indicators=use_ind)
        fd, path = tempfile.mkstemp(suffix=".lp", prefix="sdlcs_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            with solver_output(settings.verbose, "SCIP"):
                model.readProblem(path)
        finally:
            try:
                os.unlink(path)
            except OSError:
                pass
        byname = {var.name: var for var in model.getVars()}
        try:
            v = [byname[f"v{j}"] for j in range(prob.n)]
        except KeyError as exc:  # a variable in no row, no bound and not in the objective
            raise SolverError(f"SCIP's LP reader dropped variable {exc}") from None
        if prob.priority is not None:
            for j in np.nonzero(prob.priority)[0]:
                model.chgVarBranchPriority(v[j], int(prob.priority[j]))
        # The epigraph rows carry the objective: with SCIP's default feasibility tolerance
        # (1e-6) the true objective at the returned point can exceed the reported one by
        # more than a 1e-6 gap, so rows are held to 1e-8.
        model.setParam("numerics/feastol", 1e-8)
        model.setParam("limits/gap", float(settings.mip_gap))
        model.setParam("limits/absgap", 0.0)
        if settings.time_limit is not None:
            model.setParam("limits/time", float(settings.time_limit))
        for k, val in seed_params(settings.seed).items():
            model.setParam(k, val)
        model.setParam("parallel/maxnthreads", int(settings.threads))
        extra = dict(STRENGTHENED_PARAMS) if prob.meta.get("strengthened") else {}
        if prob.meta.get("strengthened") and convex_objective(prob.P):
            extra.update(CONVEX_PARAMS)
        emphasis = prob.meta.get("scip_heuristics")
        if emphasis is not None:         # the refined solve's (_restarted); parameters below win
            model.setHeuristics(getattr(scip.SCIP_PARAMSETTING, str(emphasis).upper()))
        for k, val in {**DEFAULT_PARAMS, **extra, **options}.items():
            model.setParam(k, val)
        # (not with indicator constraints: the LP reader gives them columns of their own, which
        # the original-space point would leave at 0)
        if (prob.guess is not None and _rollout_tries(settings) > 0
                and not (use_ind and prob.indicators is not None)):
            # after the LP loop, before enforcement: on the narrow models where it matters,
            # SCIP's LP points violate the epigraph rows by a hair and enforcement branches on
            # a continuous variable, so the heuristics after the node never run
            heur = _rollout_heuristic(prob, v, byname, _rollout_tries(settings))
            model.includeHeur(heur, "sdlcs_rollout",
                              "fixed-mode QP of the modes of a rollout of the mean LCS from the LP's inputs", "R",
                              priority=-2_000_000, freq=1, freqofs=0, maxdepth=-1,   # after SCIP's own
                              timingmask=scip.SCIP_HEURTIMING.AFTERLPLOOP)
            model.data["rollout"] = heur
        budget = prob.meta.get("scip_lp_budget")
        if budget:                       # the refined solve's (_restarted)
            model.includeEventhdlr(_lp_budget_handler(int(budget)), "sdlcs_lp_budget",
                                   "interrupts the search when it has spent its LP iterations")
        if prob.start is not None:
            st = np.asarray(prob.start, float)
            given = np.isfinite(st)
            if given.all():
                sol = model.createSol()
                _set_point(model, sol, v, byname, prob, st)
                accepted = model.addSol(sol, free=True)
                if not accepted:
                    log.info("SCIP rejected the MIP start (infeasible at its tolerances)")
            elif given.any():
                sol = model.createPartialSol()
                for j in np.nonzero(given)[0]:
                    model.setSolVal(sol, v[j], float(st[j]))
                model.addSol(sol, free=True)
        return model, v

    def solve(self, prob: MIQP, settings: SolverSettings) -> SolverResult:
        """Solve ``prob`` with SCIP; never raises for infeasibility or limits."""
        version = self.version()
        threshold = _restart_threshold(settings)
        _race_roots(settings)                         # checked before any work
        _rollout_tries(settings)
        _search_nodes(settings)
        _refined_params(settings)
        _refined_heuristics(settings)
        _continue_heuristics(settings)
        _refined_lp_budget(settings)
        t0 = time.perf_counter()
        try:
            model, v = self.build(prob, settings)
        except KeyError as exc:
            raise SolverError(f"SCIP rejected a parameter: {exc}; check --option names against SCIP's parameter list") from None
        _check_refined_params(model, settings)
        build = time.perf_counter() - t0
        t1 = time.perf_counter()
        probe = (prob.refine is not None and prob.start is None and threshold is not None
                 and "limits/nodes" not in settings.options and "limits/solutions" not in settings.options)
        probe_info: dict[str, Any] = {}
        try:
            if probe:
                model.setParam("limits/nodes", 1)
                _optimize(model, settings)
                if model.getStatus() == "nodelimit":
                    x, how = self._root_incumbent(model, v, prob, settings, t1)
                    probe_info = {"incumbent_from": how}
                    refined = None if x is None else self._refined(model, x, how, prob, threshold, settings, t1)
                    if refined is not None:
                        restarted = self._restarted(refined, settings, build, t1, version)
                        if restarted is not None:
                            return restarted
                    self._continue(model, settings, t1)
            else:
                _optimize(model, settings)
        except Exception as exc:  # PySCIPOpt raises plain Exceptions
            return SolverResult(Termination.ERROR, None, float("nan"), float("nan"), float("inf"), 0, build,
                                time.perf_counter() - t1, self.name, version, message=f"SCIP failed: {exc}")
        solve = time.perf_counter() - t1
        status = model.getStatus()
        nsols = model.getNSols()
        nodes = int(model.getNNodes())
        bound = float(model.getDualbound()) if status not in ("infeasible",) else float("inf")
        x = None
        obj = float("nan")
        if nsols > 0:
            sol = model.getBestSol()
            x = np.array([model.getSolVal(sol, vj) for vj in v])
            ints = prob.integer
            x[ints] = np.round(x[ints])
            obj = prob.objective(x)
        gap = relative_gap(obj if x is not None else None, bound)
        if status == "infeasible":
            term = Termination.INFEASIBLE
        elif status == "inforunbd" or status == "unbounded":
            term = Termination.INFEASIBLE if x is None else Termination.ERROR
        elif x is not None:
            term = Termination.OPTIMAL if (status in ("optimal", "gaplimit") and gap <= max(settings.mip_gap, 1e-9) * 1.0001
                                           or status == "optimal") else Termination.FEASIBLE
        elif status in ("timelimit", "nodelimit", "totalnodelimit", "stallnodelimit", "memlimit", "userinterrupt",
                        "sollimit", "bestsollimit", "restartlimit"):
            term = Termination.TIME_LIMIT_NO_INCUMBENT
        else:
            term = Termination.ERROR
        stats = {"branchings": branching_counts(model)} if settings.options.get("sdlcs/statistics") else {}
        return SolverResult(term, x, obj, bound, gap, nodes, build, solve, self.name, version,
                            message=f"SCIP status {status}",
                            info={"n_solutions": int(nsols), "lp_iterations": int(model.getNLPIterations()),
                                  "negligible_terms": dict(model.data.get("negligible_terms", {})),
                                  # (only a search the handler stopped: one that ends on its last node is done)
                                  **({"lp_budget_hit": True} if model.data.get("lp_budget_hit")
                                     and status == "userinterrupt" else {}),
                                  **({"probe": probe_info} if probe_info else {}), **_rollout_info(model), **stats})

    # ------------------------------------------------------------------ restart
    def _root_incumbent(self, model: Any, v: list[Any], prob: MIQP, settings: SolverSettings,
                        t1: float) -> tuple[np.ndarray | None, str]:
        """A feasible point after the root for the restart rule, and where it came from.

        The root's incumbent if it has one.  Otherwise the first incumbent of the original
        search within :data:`SEARCH_NODES` nodes in all, then the roots of :data:`RACE_ROOTS` other
        seeds (their heuristics start from other LP solutions; a root costs a fraction of a
        tree that finds nothing), and last the original search run on until its first
        incumbent.  Deterministic for a given ``settings.seed``.  A racing root's point serves
        the restart only; if the rule does not restart, the original search continues
        without it."""
        if model.getNSols() > 0:
            return _best_point(model, v, prob), "root"
        short = _search_nodes(settings)
        if short:
            self._until_first_incumbent(model, settings, t1, nodes=short)
            if model.getNSols() > 0:
                return _best_point(model, v, prob), "first incumbent within the search's first nodes"
            if model.getStatus() != "nodelimit":     # solved (infeasible) or out of time
                return None, "none"
        for j in range(1, _race_roots(settings) + 1):
            if settings.time_limit is not None and time.perf_counter() - t1 >= settings.time_limit:
                return None, "none"
            other, w = self.build(prob, settings.replace(seed=_race_seed(settings.seed, j),
                                                         options={**RACE_PARAMS, **settings.options}))
            other.setParam("limits/nodes", 1)
            if settings.time_limit is not None:
                other.setParam("limits/time", max(settings.time_limit - (time.perf_counter() - t1), 1e-3))
            _optimize(other, settings)
            if other.getNSols() > 0:
                x = _best_point(other, w, prob)
                other.freeProb()
                return x, f"root of race seed {j}"
            other.freeProb()
        self._until_first_incumbent(model, settings, t1)
        if model.getNSols() > 0 and model.getStatus() == "sollimit":
            return _best_point(model, v, prob), "first incumbent of the search"
        return None, "none"

    @staticmethod
    def _refined(model: Any, x: np.ndarray, how: str, prob: MIQP, threshold: float, settings: SolverSettings,
                 t1: float) -> tuple[MIQP, dict[str, Any]] | None:
        """The refined problem from the feasible point ``x``, if the gap between its cost and
        the root's bound is above ``threshold``."""
        primal, dual = prob.objective(x), float(model.getDualbound())
        gap = relative_gap(primal, dual)
        if gap <= threshold:
            return None
        if settings.time_limit is not None and time.perf_counter() - t1 >= settings.time_limit:
            return None
        t2 = time.perf_counter()
        try:
            new = prob.refine(x) if prob.refine is not None else None
        except Exception as exc:  # noqa: BLE001 - a failed refinement must not lose the search
            log.warning("SCIP restart skipped: re-compiling with the incumbent failed (%s: %s)",
                        type(exc).__name__, exc)
            return None
        if new is None or new.n != prob.n or new.meta.get("method") != prob.meta.get("method"):
            return None
        info = {"root_gap": gap, "root_bound": dual, "root_incumbent": primal, "incumbent_from": how,
                "root_time": t2 - t1, "root_nodes": int(model.getNNodes()),
                "root_lp_iterations": int(model.getNLPIterations()), "refine_time": time.perf_counter() - t2,
                **_rollout_info(model), **new.meta.get("refined", {})}
        if settings.options.get("sdlcs/statistics"):
            info["root_branchings"] = branching_counts(model)
        log.info("SCIP: root gap %.3g > %.3g; restarting from the polished incumbent (%.6g -> %.6g)", gap,
                 threshold, primal, info.get("polished_cost", float("nan")))
        return new, info

    def _restarted(self, refined: tuple[MIQP, dict[str, Any]], settings: SolverSettings, build: float, t1: float,
                   version: str) -> SolverResult | None:
        """Solve the refined problem; times and nodes include the root and the re-compile.

        The refined search runs under an LP-iteration budget (:data:`REFINED_LP_BUDGET`); one
        that spends it is searched again under the next seed from its best point, with twice
        the budget.  A user's own SCIP limits (``limits/nodes``, ``limits/totalnodes``, ...)
        apply to each search; ``settings.time_limit`` to all of them together.  None (the caller continues the original search) when no time is left or
        no refined search returns a point.  The bound is the best of the root's and the
        refined searches' (all are valid for the original problem); nodes, LP iterations and
        branchings are summed over the searches."""
        new, info = refined
        new = dataclasses.replace(new, meta={**new.meta, "scip_heuristics": _refined_heuristics(settings)})
        budget = _refined_lp_budget(settings) * (new.n + new.A_in.shape[0] + new.A_eq.shape[0])
        attempts: list[SolverResult] = []
        out_of_time = False
        while True:
            sub = settings
            if settings.time_limit is not None:
                left = settings.time_limit - (time.perf_counter() - t1)
                if left <= 0:
                    out_of_time = bool(attempts)
                    break
                sub = settings.replace(time_limit=left)
            if attempts:                  # a search that spent its budget: the next seed, twice the budget
                sub = sub.replace(seed=_race_seed(settings.seed, len(attempts)))
            sub = sub.replace(options={**settings.options, **_refined_params(settings)})
            meta = {**new.meta, "scip_lp_budget": budget * 2 ** len(attempts)} if budget else new.meta
            r = self.solve(dataclasses.replace(new, meta=meta), sub)
            attempts.append(r)
            if not r.info.get("lp_budget_hit"):
                break
            full = new.start is not None and bool(np.all(np.isfinite(new.start)))
            if r.x is not None and (not full or r.objective < new.objective(new.start)):
                new = dataclasses.replace(new, start=r.x)      # the next search starts from its best point
            log.info("SCIP restart: the refined search spent its %d LP iterations (%d nodes, gap %.3g); "
                     "searching again under another seed", budget * 2 ** (len(attempts) - 1), r.nodes, r.gap)
        found = [a for a in attempts if a.x is not None and a.termination in (Termination.OPTIMAL, Termination.FEASIBLE)]
        if not found:
            if attempts:
                log.warning("SCIP restart: the refined problem returned %s (%s); continuing the original search",
                            attempts[-1].termination.value, attempts[-1].message)
            return None
        r = min(reversed(found), key=lambda a: a.objective)    # ties: the later search
        if len(attempts) > 1:
            info = {**info, "refined_attempts": len(attempts), "refined_lp_budget": budget}
        bounds = [_finite_bound(a.bound) for a in attempts if np.isfinite(_finite_bound(a.bound))]
        r = dataclasses.replace(r, bound=max(bounds) if bounds else r.bound, nodes=sum(a.nodes for a in attempts),
                                message=("time limit reached between the refined searches" if out_of_time
                                         else attempts[-1].message),   # why the last search ended
                                info={**r.info, "lp_iterations": sum(a.info.get("lp_iterations", 0) for a in attempts),
                                      **({"branchings": {k: sum(a.info["branchings"][k] for a in attempts)
                                                         for k in r.info["branchings"]}}
                                         if all("branchings" in a.info for a in attempts) else {})})
        bound = max(_finite_bound(r.bound), _finite_bound(info["root_bound"]))
        gap = relative_gap(r.objective, bound)
        term = r.termination
        if term is Termination.FEASIBLE and gap <= max(settings.mip_gap, 1e-9) * 1.0001:
            term = Termination.OPTIMAL
        extra: dict[str, Any] = {}
        if "branchings" in r.info and "root_branchings" in info:
            extra["branchings"] = {k: r.info["branchings"][k] + info["root_branchings"].get(k, 0)
                                   for k in r.info["branchings"]}
        return SolverResult(term, r.x, r.objective, bound, gap, r.nodes + info["root_nodes"], build,
                            time.perf_counter() - t1, self.name, version, message=f"{r.message} (after a restart)",
                            info={**r.info, "restart": info, **extra,
                                  "lp_iterations": r.info.get("lp_iterations", 0) + info["root_lp_iterations"]})

    @staticmethod
    def _until_first_incumbent(model: Any, settings: SolverSettings, t1: float, nodes: int | None = None) -> None:
        """The root found no incumbent: search on until the first one (``limits/solutions``),
        so that the restart rule can judge the gap, or until ``nodes`` nodes in all (None: no
        limit).  The search is the one that would run anyway; it stops early only to let the
        rule act."""
        model.setParam("limits/nodes", -1 if nodes is None else max(int(nodes), int(model.getNNodes()) + 1))
        model.setParam("limits/solutions", 1)
        if settings.time_limit is not None:
            left = max(settings.time_limit - (time.perf_counter() - t1), 1e-3)
            model.setParam("limits/time", float(model.getSolvingTime()) + left)
        _optimize(model, settings)

    @staticmethod
    def _continue(model: Any, settings: SolverSettings, t1: float) -> None:
        """Continue the stopped search: no node limit, and a time limit on SCIP's own clock
        (which the Python work of a skipped restart did not advance) that ends the whole
        solve at ``settings.time_limit``.  With an incumbent, SCIP's primal heuristics as
        :data:`CONTINUE_HEURISTICS` says (the user's own ``heuristics/...`` options win)."""
        how = _continue_heuristics(settings)
        if how != "default" and model.getNSols() > 0:
            import pyscipopt as scip

            with solver_output(settings.verbose, "SCIP"):
                if how == "off":
                    model.setHeuristics(scip.SCIP_PARAMSETTING.OFF)
                else:
                    for h in LNS_HEURISTICS:
                        model.setParam(f"heuristics/{h}/freq", -1)
                for k, val in solver_parameters(settings.options).items():
                    if k.startswith("heuristics/"):
                        model.setParam(k, val)
        model.setParam("limits/nodes", -1)
        model.setParam("limits/solutions", -1)
        if settings.time_limit is not None:
            left = max(settings.time_limit - (time.perf_counter() - t1), 1e-3)
            model.setParam("limits/time", float(model.getSolvingTime()) + left)
        _optimize(model, settings)


def _set_point(model: Any, sol: Any, v: list[Any], byname: dict[str, Any], prob: MIQP, point: np.ndarray) -> None:
    """Write ``point`` into the SCIP solution ``sol``, the epigraph variables included (they
    carry the objective; SCIP rejects a point without them)."""
    for j in range(prob.n):
        model.setSolVal(sol, v[j], float(point[j]))
    P = sp.csc_matrix(prob.P)
    d = P.diagonal()
    if P.nnz and is_diagonal(P):
        for j in np.nonzero(d)[0]:
            model.setSolVal(sol, byname[f"t{j}"], 0.5 * float(d[j]) * float(point[j]) ** 2)
    elif P.nnz:
        model.setSolVal(sol, byname["t"], 0.5 * float(point @ (P @ point)))


def _rollout_info(model: Any) -> dict[str, Any]:
    """``{"rollout": {"calls": ..., "found": ...}}`` of a model with the rollout heuristic, else {}."""
    heur = model.data.get("rollout")
    return {"rollout": heur.info()} if heur is not None else {}


def _rollout_tries(settings: SolverSettings) -> int:
    """``settings.options["sdlcs/rollout_tries"]`` (default :data:`ROLLOUT_TRIES`), checked."""
    return _count_option(settings, "rollout_tries", ROLLOUT_TRIES, "no rollout heuristic")


def _rollout_heuristic(prob: MIQP, v: list[Any], byname: dict[str, Any], tries: int) -> Any:
    """The SCIP primal heuristic of :attr:`MIQP.guess`: after the LP loop of a node, while
    the model has no feasible point, hand the LP solution (None if the LP is not solved to
    optimality) to ``prob.guess`` and try the point it returns.  At most ``tries`` calls per
    model.  An exception inside it is logged and turns it off; it never ends the search."""
    import pyscipopt as scip

    class RolloutHeuristic(scip.Heur):
        def __init__(self) -> None:
            super().__init__()
            self.left = int(tries)
            self.calls = 0
            self.rejected = 0
            self.found = ""

        def info(self) -> dict[str, Any]:
            """Calls made, points SCIP rejected, and which candidate's point it took ("" if none)."""
            return {"calls": self.calls, "rejected": self.rejected, "found": self.found}

        def heurexec(self, heurtiming: Any, nodeinfeasible: bool) -> dict[str, Any]:
            m = self.model
            if self.left <= 0 or m.getNSols() > 0:
                return {"result": scip.SCIP_RESULT.DIDNOTRUN}
            self.left -= 1
            self.calls += 1
            # PySCIPOpt's callback cannot raise: an exception there would end the solve as an error
            try:
                lp = (np.array([m.getSolVal(None, x) for x in v])
                      if m.getLPSolstat() == scip.SCIP_LPSOLSTAT.OPTIMAL else None)
                point, source = prob.guess(prob, lp)
                if point is None:
                    return {"result": scip.SCIP_RESULT.DIDNOTFIND}
                sol = m.createOrigSol(self)          # in the original space: presolve may have aggregated v
                _set_point(m, sol, v, byname, prob, point)
                if m.trySol(sol, printreason=False, free=True):
                    self.found = source
                    return {"result": scip.SCIP_RESULT.FOUNDSOL}
            except Exception as exc:  # noqa: BLE001 - a failed heuristic must not end the search
                log.warning("rollout heuristic failed (%s: %s); SCIP goes on without it", type(exc).__name__, exc)
                self.left = 0
                return {"result": scip.SCIP_RESULT.DIDNOTFIND}
            self.rejected += 1
            log.debug("SCIP rejected the rollout heuristic's point (infeasible at its tolerances)")
            return {"result": scip.SCIP_RESULT.DIDNOTFIND}

    return RolloutHeuristic()


def _lp_budget_handler(budget: int) -> Any:
    """An event handler that interrupts the search after a node whose LP iterations (all of
    the model's so far) reach ``budget``, and notes it in ``model.data["lp_budget_hit"]``."""
    import pyscipopt as scip

    class LPBudget(scip.Eventhdlr):
        def eventinit(self) -> None:
            self.model.catchEvent(scip.SCIP_EVENTTYPE.NODESOLVED, self)

        def eventexit(self) -> None:
            self.model.dropEvent(scip.SCIP_EVENTTYPE.NODESOLVED, self)

        def eventexec(self, event: Any) -> None:
            if self.model.getNLPIterations() >= budget and not self.model.data.get("lp_budget_hit"):
                self.model.data["lp_budget_hit"] = True
                self.model.interruptSolve()

    return LPBudget()


def _optimize(model: Any, settings: SolverSettings) -> None:
    """``model.optimize()`` with SCIP's and SoPlex's direct prints kept off the command's
    output (:func:`~sdlcs.solvers.base.solver_output`): logged at DEBUG level, or with
    ``verbose`` shown on stderr."""
    with solver_output(settings.verbose, "SCIP"):
        model.optimize()


def _best_point(model: Any, v: list[Any], prob: MIQP) -> np.ndarray:
    """SCIP's best solution as a flat vector, binaries rounded."""
    sol = model.getBestSol()
    x = np.array([model.getSolVal(sol, vj) for vj in v])
    x[prob.integer] = np.round(x[prob.integer])
    return x


def _race_seed(seed: int, j: int) -> int:
    """The seed of the ``j``-th racing root after ``seed`` (far from the seeds a user tries)."""
    return (int(seed) + 7919 * j) % 2**31


def _finite_bound(b: float) -> float:
    """SCIP's ±1e20 ("no bound") as ±inf."""
    return float("-inf") if b <= -1e19 else float("inf") if b >= 1e19 else float(b)
