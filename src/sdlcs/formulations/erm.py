r"""Baseline [13]: expected residual minimization (ERM), Drnach & Zhao, RA-L 2021.

The plan minimizes the paper's eq. (4),

.. math::

    \sum_{k=0}^{N-1} \Big( \bar x_k^\top Q \bar x_k + u_k^\top R u_k
        + \beta \sum_{i=1}^{n_c} \mathbb{E}\big[\min(\lambda_{k+1,i},\, y_{k+1,i})^2\big] \Big),

with ψ = min as the NCP function and ``y_{k+1,i} ~ N(ȳ_{k+1,i}, σ_{k,i}²)``, so every term has
the closed form of :func:`sdlcs.solvers.nlp.expected_min_squared`.  As in the MPCC the authors of
the paper solved with PYROBOCOP, the plan is constrained by

- the nominal dynamics (14b): ``x̄_{k+1} = A x̄_k + B u_k + C̄ λ_{k+1} + g``, ``x̄_0 = x_s``;
- the input box and ``0 <= λ <= λ_u`` (14d);
- the complementarity of the mean gaps ``ȳ_{k+1} = D x̄_k + E u_k + F̄ λ_{k+1} + h``,
  ε-relaxed like the paper's MIQP (option ``complementarity="eps"``, the default):
  ``ȳ >= 0``, ``λ >= 0`` and ``λ (ȳ − ε) <= 0``, i.e. a force only where the gap is at most
  ε — exactly the set of the deterministic twin of eq. (14) (contact: 0 <= ȳ <= ε; no
  contact: λ = 0, ȳ >= 0).  ``complementarity="exact"`` uses ``λ ȳ <= 0`` instead;
- ``ȳ <= M`` (option ``gap_upper="M"``, the default; None drops it): the paper's M "is a valid
  upper bound for λ_k, y_k", and the MIQP imposes it through (14i); keeping it gives ERM
  with β = 0 exactly the deterministic twin's feasible set (on the dual manipulators the
  friction gap y+ would otherwise exceed M = 50);
- the task's state constraints on the **mean**, untightened: ``a_l' x̄_k <= b_l``.  The
  baselines do not propagate covariance ("they fail to capture the stochastic evolution of
  states", Sec. I), so :attr:`Plan.Sigma_x`, ``psi`` and ``tightening`` are zero and the
  margins passed to verification are those of ``prepare(..., stochastic=False)``.  The
  option ``state_constraints`` ("all", "terminal", "none") selects which ones are imposed.

Modelling choices (documented interpretations, not statements of [13])
---------------------------------------------------------------------
σ of the gap
    [13] puts the uncertainty in the complementarity parameters; the state is nominal.  So
    σ_{k,i} is the std of ``y_{k+1,i}`` given x̄_k, u_k and λ_{k+1} from the parametric
    uncertainty of F and h and the contact noise V:
    ``σ_{k,i}² = Σ_draws (Σ_{e in draw, row i} σ_e · (λ_{k+1,j} for F_ij, 1 for h_i))² + V_ii``
    (entries of one shared draw in one row add before squaring).  ``sigma="decision"`` (the
    default) keeps λ as the decision, as [13] does for an uncertain friction coefficient;
    ``sigma="wc"`` evaluates it at λ_wc (the MIQPCC's "param" ψ, a constant).  The state
    covariance is *not* included.  A floor ``sigma_floor`` (default 1e-9) is added in
    quadrature so that σ is smooth and positive: ``sqrt(floor² + σ²)``.
ERM pairs
    ``erm_pairs="uncertain"`` (default) puts an ERM term on every pair whose gap has some
    uncertainty (σ not identically 0) — the stochastic complementarity of [13]; a pair with
    no uncertainty has ``E[min(λ, y)²] = min(λ, ȳ)²``, which is not smooth and is bounded
    by the complementarity constraint anyway.  ``erm_pairs="all"`` adds the terms of every
    pair, smoothed by ``sigma_floor`` (raise ``sigma_floor``, e.g. to 1e-4, for that).
Relaxation and homotopy
    The complementarity rows are relaxed in the Scholtes way, ``λ_m (ȳ_m − c_m) <= s``, and
    IPOPT solves a sequence ``s = s0, s0·s_factor, ...`` down to ``s_final`` (defaults 1e-2,
    0.1, 1e-8: seven stages), each stage warm-started from the previous one (primal and
    dual).  Then (``polish=True``, default) the modes identified at the last stage are fixed
    (contact where ``λ_m >= ȳ_m − c_m``: ``ȳ_m <= c_m``; else ``λ_m = 0``) and the NLP is
    solved once more without complementarity rows, which removes the "leak" forces
    ``λ ≈ s/gap`` of a Scholtes point; if that fails, a second identification also frees the
    pairs with ``λ_m < 10 sqrt(s_final)``; if that fails too, the relaxed point is kept and
    ``info["polish"]`` says why.  A point is a plan only when the last stage converged and
    ``max_m [λ_m (ȳ_m − c_m)]_+ <= s_final + comp_tol`` (``comp_tol`` default
    :data:`sdlcs.solvers.nlp.COMP_TOL`).
Initial guess
    ``init="deterministic"`` (default): the deterministic MIQP plan of the same task
    (``sdlcs.solve(..., method="deterministic")``, SCIP unless ``init_solver``), which is
    feasible for the ε-form of ERM.  The compiler does not solve it: :func:`sdlcs.api.compile`
    does, caches it per (system, task, init solver) within the process (so a β sweep solves
    it once), and passes it in as an :class:`InitialGuess`.  If it fails, or with
    ``init="rollout"``, a nominal rollout with u = 0 (clipped to the box) and the exact LCP
    at every step (:func:`sdlcs.evaluation.step.lcs_step`) is used.  A
    :class:`~sdlcs.plan.Plan` or a mapping with "x", "u", "lam" may be passed as ``init`` too.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import ModelTypeError, TaskError
from sdlcs.solvers.miqp import Block
from sdlcs.solvers.nlp import COMP_TOL, NLP, GapStd, Relaxation, expected_min_squared
from sdlcs.model.system import SDLCS
from sdlcs.model.task import StateInequalities, Task
from sdlcs.formulations.base import Compiled
from sdlcs.formulations.common import Margins, check_options, layout, linear_blocks, prepare

__all__ = ["compile_erm", "expected_min_squared", "gap_std_model", "initial_guess", "rollout", "assemble_nlp", "ERM_DEFAULTS"]

log = logging.getLogger(__name__)

#: Defaults of the options shared by the NLP baselines.
ERM_DEFAULTS: dict[str, Any] = {
    "beta": 1e3,
    "complementarity": "eps",
    "sigma": "decision",
    "sigma_floor": 1e-9,
    "erm_pairs": "uncertain",
    "s0": 1e-2,
    "s_final": 1e-8,
    "s_factor": 0.1,
    "comp_tol": COMP_TOL,
    "polish": True,
    "state_constraints": "all",
    "gap_upper": "M",
    "init": "deterministic",
    "init_solver": None,
    "init_time_limit": None,
}


# --------------------------------------------------------------------------- σ model
def gap_std_model(system: SDLCS, N: int, lay: dict[str, Block], *, sigma: str = "decision",
                  lambda_wc: np.ndarray | None = None, floor: float = 1e-9) -> GapStd:
    """The std σ_{k,i} of ``y_{k+1,i}`` from the parametric uncertainty of F, h and V.

    Parameters
    ----------
    system : SDLCS
    N : int
    lay : dict of str to Block
        The NLP layout (needs the "lam" block).
    sigma : {"decision", "wc"}
        "decision": σ depends on the decision λ_{k+1}; "wc": evaluated at ``lambda_wc``.
    lambda_wc : ndarray (nc,), optional
        Needed for ``sigma="wc"``.
    floor : float
        Added in quadrature (smoothing).

    Returns
    -------
    GapStd
        Pairs ordered ``m = k nc + i``.
    """
    if sigma not in ("decision", "wc"):
        raise TaskError(f"sigma must be 'decision' or 'wc', got {sigma!r}")
    nc = system.nc
    n = sum(b.size for b in lay.values())
    draws, stds = system.uncertain_entries()
    # per draw and contact row: coefficients on λ_j and a constant
    contrib: list[tuple[int, np.ndarray, float]] = []
    pos = 0
    for d in draws:
        rows: dict[int, tuple[np.ndarray, float]] = {}
        for e in d:
            s = float(stds[pos])
            pos += 1
            if e[0] == "F":
                i, j = int(e[1]), int(e[2])
                a, b = rows.get(i, (np.zeros(nc), 0.0))
                a = a.copy()
                a[j] += s
                rows[i] = (a, b)
            elif e[0] == "h":
                i = int(e[1])
                a, b = rows.get(i, (np.zeros(nc), 0.0))
                rows[i] = (a, b + s)
            # entries of C do not enter y
        for i, (a, b) in sorted(rows.items()):
            contrib.append((i, a, b))
    const = np.tile(np.diag(system.V).astype(float), N)
    uncertain = np.tile(np.diag(system.V) > 0, N)
    for i, a, b in contrib:
        if np.any(a != 0) or b != 0:
            uncertain[i::nc] = True
    S_rows, S_cols, S_vals, offs, rpair = [], [], [], [], []
    lam_off = lay["lam"].offset
    R = 0
    for k in range(N):
        for i, a, b in contrib:
            m = k * nc + i
            if sigma == "wc" or not np.any(a != 0):
                lw = np.zeros(nc) if lambda_wc is None else np.asarray(lambda_wc, float)
                if sigma == "wc" and lambda_wc is None and np.any(a != 0):
                    raise TaskError("gap_std_model: sigma='wc' needs lambda_wc")
                const[m] += float(a @ lw + b) ** 2
                continue
            for j in np.nonzero(a)[0]:
                S_rows.append(R)
                S_cols.append(lam_off + k * nc + int(j))
                S_vals.append(float(a[j]))
            offs.append(b)
            rpair.append(m)
            R += 1
    S = sp.csr_matrix((S_vals, (S_rows, S_cols)), shape=(R, n))
    return GapStd(S=S, offset=np.array(offs, float), row_pair=np.array(rpair, dtype=int), const=const,
                  uncertain=uncertain, floor=float(floor))


# ----------------------------------------------------------------------- initial guess
@dataclass(frozen=True, eq=False)
class InitialGuess:
    """An initial guess of the NLP baselines with its provenance.

    The API layer (:func:`sdlcs.api.compile`) builds one from the deterministic MIQP plan
    when ``init="deterministic"``; a user may pass one too.

    Attributes
    ----------
    x, u, lam : ndarray
        (N + 1, nx), (N, nu), (N, nc).
    source : str
        What it is ("deterministic", "given", ...), recorded in the plan's options.
    info : dict
        Recorded in the plan's info ("init", "init_time", "init_cached", ...).
    """

    x: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    source: str = "given"
    info: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def rollout_after(note: str, elapsed: float) -> "InitialGuess":
        """A marker that asks for the nominal rollout, with the note of why (arrays empty)."""
        return InitialGuess(x=np.zeros(0), u=np.zeros(0), lam=np.zeros(0), source="rollout",
                            info={"init": "rollout", "init_time": elapsed, "init_cached": False, "init_note": note})


def rollout(system: SDLCS, task: Task, u_min: np.ndarray, u_max: np.ndarray,
            lambda_u: np.ndarray) -> dict[str, np.ndarray]:
    """Nominal rollout with u = 0 (clipped to the box) and the exact LCP at every step.

    λ_{k+1} solves ``0 <= λ ⊥ F λ + D x_k + E u_k + h >= 0`` (:func:`sdlcs.evaluation.step.lcs_step`,
    the package's one step function; if F is not a P-matrix the documented choice rule picks
    one solution), clipped to ``[0, λ_u]``; where the LCP is not solved, λ = 0.
    """
    from sdlcs.evaluation.step import lcs_step

    N = task.N
    u = np.tile(np.clip(0.0, u_min, u_max), (N, 1)).astype(float)
    x = np.empty((N + 1, system.nx))
    lam = np.zeros((N, system.nc))
    x[0] = task.x0
    dead = np.zeros(1, bool)
    for k in range(N):
        st = lcs_step(system, x[k][None], u[k], dead=dead, lam_max=lambda_u)
        lam[k], x[k + 1], dead = st.lam[0], st.x[0], st.dead
    if dead[0]:
        log.warning("initial guess: the nominal rollout diverges (its state is not finite from some step on); "
                    "IPOPT starts from NaN-free zeros there")
        x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    return {"x": x, "u": u, "lam": lam}


def initial_guess(system: SDLCS, task: Task, m: Margins, init: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The initial guess of the NLP baselines (see the module docstring).

    ``init`` is "rollout", an :class:`InitialGuess`, a :class:`~sdlcs.plan.Plan` or a
    mapping with "x", "u", "lam".  The default "deterministic" is resolved by
    :func:`sdlcs.api.compile` before the compiler runs.

    Returns
    -------
    guess : dict with "x", "u", "lam"
    info : dict
        "init" (what was used), "init_time" (s), "init_cached", and "init_note" on fallback.
    """
    t0 = time.perf_counter()
    if isinstance(init, InitialGuess) and init.source == "rollout":
        g = rollout(system, task, m.u_min, m.u_max, m.lambda_u)
        return g, {**init.info, "init_time": init.info.get("init_time", 0.0) + time.perf_counter() - t0}
    if isinstance(init, str):
        if init == "rollout":
            g = rollout(system, task, m.u_min, m.u_max, m.lambda_u)
            return g, {"init": "rollout", "init_time": time.perf_counter() - t0, "init_cached": False}
        if init == "deterministic":
            raise TaskError("init='deterministic' solves the deterministic MIQP first, which the API layer does: "
                            "compile with sdlcs.compile or sdlcs.solve, or pass init='rollout' or a Plan")
        raise TaskError(f"init must be 'deterministic', 'rollout', a Plan or a mapping with x, u, lam; got {init!r}")
    if isinstance(init, Mapping) or hasattr(init, "lam"):
        get = (lambda k: init[k]) if isinstance(init, Mapping) else (lambda k: getattr(init, k))
        try:
            g = {k: np.asarray(get(k), dtype=float) for k in ("x", "u", "lam")}
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            raise ModelTypeError(f"init: a mapping or Plan needs arrays x, u, lam ({exc})") from None
        N = task.N
        want = {"x": (N + 1, system.nx), "u": (N, system.nu), "lam": (N, system.nc)}
        for k, shp in want.items():
            if g[k].shape != shp:
                raise TaskError(f"init: {k} has shape {g[k].shape}, expected {shp}")
        if isinstance(init, InitialGuess) and init.info:
            return g, dict(init.info)
        return g, {"init": "given", "init_time": time.perf_counter() - t0, "init_cached": False}
    raise ModelTypeError(f"init must be 'deterministic', 'rollout', a Plan or a mapping, got {type(init).__name__}")


# --------------------------------------------------------------------------- assembly
def _filter_ineq(m: Margins, which: str, N: int) -> Margins:
    if which == "all":
        return m
    if which not in ("terminal", "none"):
        raise TaskError(f"state_constraints must be 'all', 'terminal' or 'none', got {which!r}")
    ineq = m.ineq
    keep = (ineq.k == N) if which == "terminal" else np.zeros(len(ineq), bool)
    sub = StateInequalities(a=ineq.a[keep], b=ineq.b[keep], k=ineq.k[keep], share=ineq.share[keep],
                            constraint=ineq.constraint[keep], names=tuple(n for n, f in zip(ineq.names, keep) if f))
    return replace(m, ineq=sub, alpha=m.alpha[keep], kappa=m.kappa[keep], tightening=m.tightening[keep])


def _positive(name: str, v: Any, *, allow_zero: bool = False) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ModelTypeError(f"{name} must be a number, got {v!r}") from None
    if not np.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise TaskError(f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {v!r}")
    return f


def assemble_nlp(system: SDLCS, task: Task, method: str, opts: dict[str, Any], *,
                 pair_rules: Callable[[GapStd, dict[str, Any]], dict[str, Any]]) -> Compiled:
    """Assemble the NLP of a baseline (shared by ERM and [14]).

    ``pair_rules(sigma_model, opts)`` returns a dict of per-pair arrays ``gap_lo``,
    ``gap_lo_sigma``, ``comp``, ``comp_shift``, ``comp_shift_sigma``, ``forced_zero`` and
    optional ``info``/``notes``.
    """
    t0 = time.perf_counter()
    beta = _positive("beta", opts["beta"], allow_zero=True)
    floor = _positive("sigma_floor", opts["sigma_floor"])
    s0 = _positive("s0", opts["s0"])
    s_final = _positive("s_final", opts["s_final"])
    factor = _positive("s_factor", opts["s_factor"])
    comp_tol = _positive("comp_tol", opts["comp_tol"])
    if not factor < 1:
        raise TaskError(f"s_factor must be in (0, 1), got {factor!r}")
    if opts["erm_pairs"] not in ("uncertain", "all"):
        raise TaskError(f"erm_pairs must be 'uncertain' or 'all', got {opts['erm_pairs']!r}")

    m = prepare(system, task, stochastic=False)
    m = _filter_ineq(m, opts["state_constraints"], task.N)
    N, nx, nc = task.N, system.nx, system.nc
    lay = dict(layout(system, N))
    n0 = sum(b.size for b in lay.values())
    lay["y"] = Block(n0, (N, nc))
    blk = linear_blocks(system, N, lay)
    n = blk["n"]
    M = N * nc
    sy, sl = lay["y"].slice, lay["lam"].slice
    gap_index = np.arange(sy.start, sy.stop)
    lam_index = np.arange(sl.start, sl.stop)

    sig = gap_std_model(system, N, lay, sigma=opts["sigma"], lambda_wc=m.lambda_wc, floor=floor)
    rules = pair_rules(sig, opts)

    # objective (14a): Σ_{k<N} x̄'Qx̄ + u'Ru -> ½ v'Pv
    Px = sp.block_diag([sp.kron(sp.identity(N), task.Q), sp.csr_matrix((nx, nx))])
    Pu = sp.kron(sp.identity(N), task.R)
    P = sp.block_diag([2.0 * Px, 2.0 * Pu, sp.csr_matrix((n - lay["lam"].offset, n - lay["lam"].offset))], format="csc")
    P.eliminate_zeros()

    # equalities: dynamics (14b) and the gap definition ȳ = Y v + h
    Ysel = sp.csr_matrix((np.ones(M), (np.arange(M), gap_index)), shape=(M, n))
    A_eq = sp.vstack([blk["dyn"], blk["Y"] - Ysel], format="csr")
    b_eq = np.concatenate([blk["dyn_rhs"], -blk["h"]])
    ineq = m.ineq
    if len(ineq):
        A_in = blk["X"](ineq.k, ineq.a).tocsr()
        b_in = ineq.b.copy()  # untightened: the baselines impose the constraints on the mean
        names = tuple(f"state constraint (mean) {nm}" for nm in ineq.names)
    else:
        A_in, b_in, names = sp.csr_matrix((0, n)), np.zeros(0), ()

    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    sx, su, sz = lay["x"].slice, lay["u"].slice, lay["z"].slice
    lb[sx.start:sx.start + nx] = ub[sx.start:sx.start + nx] = task.x0
    lb[su] = np.tile(m.u_min, N)
    ub[su] = np.tile(m.u_max, N)
    lb[sl] = 0.0
    ub[sl] = np.tile(m.lambda_u, N)
    forced = np.asarray(rules["forced_zero"], bool)
    ub[lam_index[forced]] = 0.0
    lb[sz] = ub[sz] = 0.0

    # fold a constant σ into the constants, so only decision-dependent σ stays nonlinear
    gap_lo = np.array(rules["gap_lo"], float)
    gap_lo_sigma = np.array(rules["gap_lo_sigma"], float)
    comp_shift = np.array(rules["comp_shift"], float)
    comp_shift_sigma = np.array(rules["comp_shift_sigma"], float)
    const_sig = ~sig.depends_on_v
    sig0 = sig.value(np.zeros(n))
    gap_lo[const_sig] += gap_lo_sigma[const_sig] * sig0[const_sig]
    gap_lo_sigma[const_sig] = 0.0
    comp_shift[const_sig] += comp_shift_sigma[const_sig] * sig0[const_sig]
    comp_shift_sigma[const_sig] = 0.0
    lin_lo = gap_lo_sigma == 0
    lb[gap_index[lin_lo]] = np.maximum(lb[gap_index[lin_lo]], gap_lo[lin_lo])
    if opts["gap_upper"] == "M":
        ub[gap_index] = task.M
    elif opts["gap_upper"] is not None:
        raise TaskError(f"gap_upper must be 'M' (ȳ <= M, as the paper's M bounds λ and y) or None, got {opts['gap_upper']!r}")

    erm_on = sig.uncertain if opts["erm_pairs"] == "uncertain" else np.ones(M, bool)
    erm_weight = np.where(erm_on, beta, 0.0)
    schedule = Relaxation.geometric(s0, s_final, factor)
    if len(schedule) > 100:
        raise TaskError(f"the homotopy s0={s0:g} -> s_final={s_final:g} with s_factor={factor:g} has {len(schedule)} "
                        f"stages; use a smaller s_factor (at most 100 stages)")
    relax = Relaxation(kind="scholtes", schedule=schedule, comp_tol=comp_tol, polish=bool(opts["polish"]))

    guess, init_info = initial_guess(system, task, m, opts["init"])
    v0 = np.zeros(n)
    v0[sx] = guess["x"].ravel()
    v0[su] = guess["u"].ravel()
    v0[sl] = np.clip(guess["lam"].ravel(), lb[sl], ub[sl])
    v0[sy] = (blk["Y"] @ v0) + blk["h"]

    prob = NLP(P=P, q=np.zeros(n), c=0.0, A_eq=A_eq, b_eq=b_eq, A_in=A_in, b_in=b_in, lb=lb, ub=ub, layout=lay,
               lam_index=lam_index, gap_index=gap_index, sigma=sig, erm_weight=erm_weight, gap_lo=gap_lo,
               gap_lo_sigma=gap_lo_sigma, comp=np.asarray(rules["comp"], bool), comp_shift=comp_shift,
               comp_shift_sigma=comp_shift_sigma, relaxation=relax, row_names_in=names, start=v0,
               meta={"method": method})
    build = time.perf_counter() - t0
    rec = {k: (v if isinstance(v, (str, int, float, bool, type(None))) else
               [float(x) for x in v] if isinstance(v, (tuple, list)) else
               v.source if isinstance(v, InitialGuess) else
               ("plan" if hasattr(v, "lam") else type(v).__name__)) for k, v in opts.items()}
    info: dict[str, Any] = {**init_info, "n_erm_terms": int(np.count_nonzero(erm_weight)),
                            "n_comp_rows": int(np.count_nonzero(prob.comp)),
                            "n_uncertain_pairs": int(sig.uncertain.sum()), "homotopy_schedule": list(relax.schedule),
                            "state_constraints_imposed": len(ineq), "tightening": "none (mean constraints)"}
    info.update(rules.get("info", {}))
    if rules.get("notes"):
        info["notes"] = list(rules["notes"])
    log.info("%s: %d variables, %d equalities, %d linear inequalities, %d complementarity rows, %d ERM terms, "
             "built in %.3f s (initial guess: %s, %.3f s)", method, n, A_eq.shape[0], A_in.shape[0],
             info["n_comp_rows"], info["n_erm_terms"], build, init_info["init"], init_info["init_time"])
    return Compiled(method=method, kind="nlp", problem=prob, system=system, task=task, margins=m, build_time=build,
                    options=rec, info=info)


def _erm_rules(complementarity: str, eps: float) -> Callable[[GapStd, dict[str, Any]], dict[str, Any]]:
    if complementarity not in ("eps", "exact"):
        raise TaskError(f"complementarity must be 'eps' (the paper's ε-relaxation) or 'exact', got {complementarity!r}")

    def rules(sig: GapStd, opts: dict[str, Any]) -> dict[str, Any]:
        M = sig.M
        shift = eps if complementarity == "eps" else 0.0
        return {"gap_lo": np.zeros(M), "gap_lo_sigma": np.zeros(M), "comp": np.ones(M, bool),
                "comp_shift": np.full(M, shift), "comp_shift_sigma": np.zeros(M), "forced_zero": np.zeros(M, bool),
                "info": {"complementarity": ("λ(ȳ − ε) <= 0, ȳ >= 0 (ε-relaxed, the deterministic twin's set)"
                                             if complementarity == "eps" else "λ ȳ <= 0, ȳ >= 0 (exact)")}}
    return rules


def compile_erm(system: SDLCS, task: Task, **options: Any) -> Compiled:
    """Compile the ERM baseline of [13] (the paper's eq. (4)) as an MPCC for IPOPT.

    Parameters
    ----------
    system : SDLCS
    task : Task
    beta : float, default 1e3
        The ERM weight β of eq. (4) (the paper's Tables use 1e3, 1e4, 1e5).
    complementarity : {"eps", "exact"}, default "eps"
        The ε-relaxed complementarity of the paper's MIQP, or exact complementarity.
    sigma : {"decision", "wc"}, default "decision"
        σ of the gap as a function of the decision λ, or at λ_wc.
    sigma_floor : float, default 1e-9
        Smoothing floor of σ.
    erm_pairs : {"uncertain", "all"}, default "uncertain"
        Which pairs carry an ERM term.
    s0, s_factor, s_final : float, defaults 1e-2, 0.1, 1e-8
        The Scholtes homotopy ``s = s0, s0·s_factor, ..., s_final`` (at most 100 stages).
    comp_tol : float, default 1e-7
        The final relaxed complementarity must be at most ``s_final + comp_tol``.
    polish : bool, default True
        Fix the identified modes and re-solve without complementarity rows (module docstring).
    gap_upper : {"M", None}, default "M"
        Impose ȳ <= M as the paper's MIQP does.
    state_constraints : {"all", "terminal", "none"}, default "all"
        Which of the task's state constraints are imposed (on the mean, untightened).
    init : "deterministic", "rollout", InitialGuess, Plan or mapping, default "deterministic"
        The initial guess (module docstring); "deterministic" is resolved by :func:`sdlcs.api.compile`.
    init_solver : str, optional
        MIQP backend of the deterministic initial guess (default SCIP; read by :func:`sdlcs.api.compile`).
    init_time_limit : float, optional
        Time limit of that MIQP (its incumbent is used; read by :func:`sdlcs.api.compile`).

    Returns
    -------
    Compiled
        ``kind == "nlp"``; ``problem`` is an :class:`sdlcs.solvers.nlp.NLP`.
    """
    opts = {**ERM_DEFAULTS, **options}
    check_options(options, set(ERM_DEFAULTS), "erm")
    return assemble_nlp(system, task, "erm", opts, pair_rules=_erm_rules(opts["complementarity"], task.eps))
