"""Monte Carlo evaluation of a plan by exact LCP rollouts (paper Sec. V-D).

Each sample draws the uncertain entries of C, F and h (once per trajectory by default, or
at every step) and the noise w_k (and v_k) at every step, then rolls the plan's open-loop u
forward, solving the contact LCP ``0 <= λ ⊥ F_s λ + D x + E u + h_s + v >= 0`` exactly
(ε = 0) at each step with the certified solvers of :mod:`sdlcs.evaluation.lcp`.  A sample *violates*
if any untightened state inequality ``a_l' x_k <= b_l`` of the task fails at any of its
steps (BENCHMARKS.md); ``a' x > b + 1e-9 max(1, |b|)`` counts as a failure.

Replays
-------
``"exact"``
    The LCP as it is: what a physical simulator with exact contact does.
``"eps-consistent"``
    The LCP shifted by the plan's slack: ``0 <= λ ⊥ y − s_k >= 0`` with ``s_{k,i} = ȳ_{k+1,i}``
    where the plan is in contact (z = 1) and 0 elsewhere.  With no noise it reproduces the
    plan's x̄ exactly (BENCHMARKS.md, last section).

Choice among several LCP solutions
----------------------------------
Where F is not a P-matrix the LCP may have several solutions; the solver's documented rule
(:mod:`sdlcs.evaluation.lcp`) picks the one whose active set is closest to the plan's active set at
that step, then the smallest total force.  The evaluation counts the sample-steps where a
choice was made and those where the candidates differ in ``C λ`` (which drives the state).
A sample whose LCP could not be solved at some step is counted as a violation (the
conservative reading) and reported in ``lcp_unsolved``; so is a sample whose q or state
becomes non-finite (a diverging rollout: it is not rolled on, its later states are NaN,
which then also shows in ``mean`` and ``cov``).

Engines
-------
Blocks are rolled out by the compiled kernel of :mod:`sdlcs.evaluation.kernels` (all steps of a
block of samples in one call, the statistics included).  It ports the enumeration of
:mod:`sdlcs.evaluation.lcp` operation by operation and gives the same numbers as the general path,
``rollout_block(..., engine="reference")`` (one :func:`~sdlcs.evaluation.step.lcs_step` per
step: a :func:`~sdlcs.evaluation.lcp.solve_lcp_batch` call and NumPy dynamics), which stays
available and decides the rare samples the kernel leaves to it (degenerate LCPs that
:mod:`sdlcs.evaluation.lcp` settles by an LP).  Only the order in which a block's partial
sums are added differs (fixed, so still bit-for-bit reproducible).

Randomness and determinism
--------------------------
Samples are grouped in blocks of :data:`BLOCK` samples.  Block ``b`` draws its numbers from
``numpy.random.Generator(numpy.random.SFC64(SeedSequence(seed, spawn_key=(b,))))`` (its
``standard_normal`` stream) in a fixed order: the parameter draws (S, n_draws) or, with
``per_step_params``, (S, N, n_draws), then the noise w (N, S, rw), then v (N, S, rv), each
in C order.  The numbers are produced by a compiled port of NumPy's SFC64 and ziggurat
(:func:`sdlcs.evaluation.kernels.standard_normals`, three times faster than NumPy's own PCG64
stream, which an earlier version used), checked once per process against NumPy, which
generates them itself should they ever differ.  Every block is rolled out alone and
partial sums are combined in block order, so the numbers for a seed are bit-for-bit the
same for any chunk size and any number of workers.
"""

from __future__ import annotations

import collections.abc
import html

import functools
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy.stats import binomtest

from sdlcs.io.npz import load_npz, save_npz
from sdlcs.errors import PlanFileError, TaskError
from sdlcs.evaluation.lcp import AUTO_ENUM_N
from sdlcs.evaluation.parallel import run_units
from sdlcs.evaluation.step import lcs_step, matvec_lr
from sdlcs.plan import Plan
from sdlcs.model.system import SDLCS
from sdlcs.model.validate import check_seed

__all__ = ["BLOCK", "REPLAYS", "MAX_SAMPLES", "MAX_TRAJECTORY_BYTES", "Evaluation", "evaluate", "check_arguments",
           "clopper_pearson", "RolloutModel", "block_moments", "merge_moments", "trajectory_stats", "combine"]

log = logging.getLogger(__name__)

#: Samples per random-number block (fixed: changing it changes the numbers of a seed).
BLOCK = 4096
REPLAYS = ("exact", "eps-consistent")
EVAL_FORMAT = "1.0"
_VIOL_TOL = 1e-9


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided confidence interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def _factor(cov: np.ndarray) -> np.ndarray:
    """L with L L' = cov for a PSD cov, keeping only the non-zero directions."""
    if not np.any(cov):
        return np.zeros((cov.shape[0], 0))
    vals, vecs = np.linalg.eigh(cov)
    keep = vals > 1e-14 * max(1.0, float(vals.max()))
    return vecs[:, keep] * np.sqrt(vals[keep])[None, :]


@dataclass(frozen=True, eq=False)
class RolloutModel:
    """Everything a rollout needs, precomputed once from a plan.

    Attributes
    ----------
    system : SDLCS
    u : ndarray (N, nu)
    x0 : ndarray (nx,)
    shift : ndarray (N, nc)
        The slack subtracted from y in the ε-consistent replay (zeros for "exact").
    prefer : ndarray of bool (N, nc)
        The plan's active set, used to choose among several LCP solutions.
    a, b, k, names : ndarray
        The untightened state inequalities a_l' x_{k_l} <= b_l that count.
    Lw, Lv : ndarray
        Factors of W and V (nx × rw, nc × rv).
    draw_target, draw_index, draw_std, draw_id : ndarray
        The uncertain entries: target (0 = C, 1 = F, 2 = h), flat index, std, and which
        standard-normal draw drives it.
    n_draws : int
    per_step_params : bool
    center : ndarray (N + 1, nx) or None
        The plan's x̄: the second moments are summed over the deviations from it
        (:func:`block_moments`), so that a large mean costs no digits of a small spread.
    """

    system: SDLCS
    u: np.ndarray
    x0: np.ndarray
    shift: np.ndarray
    prefer: np.ndarray
    a: np.ndarray
    b: np.ndarray
    k: np.ndarray
    names: tuple[str, ...]
    Lw: np.ndarray
    Lv: np.ndarray
    draw_target: np.ndarray
    draw_index: np.ndarray
    draw_std: np.ndarray
    draw_id: np.ndarray
    n_draws: int
    per_step_params: bool
    center: np.ndarray | None = None

    @classmethod
    def from_plan(cls, plan: Plan, replay: str = "exact", per_step_params: bool = False,
                  system: SDLCS | None = None, terminal_only: bool = False) -> "RolloutModel":
        """Build the rollout model of ``plan`` (optionally against another ``system``).

        ``terminal_only`` counts only the inequalities at k = N, the paper's rule for the
        baselines (Sec. V-D).
        """
        if replay not in REPLAYS:
            raise TaskError(f"replay must be one of {REPLAYS}, got {replay!r}")
        s = system or plan.system
        N = plan.N
        if replay == "eps-consistent":
            shift = np.where(plan.z > 0.5, plan.y, 0.0)
        else:
            shift = np.zeros((N, s.nc))
        scale = np.maximum(1.0, np.abs(plan.lam).max(axis=1, keepdims=True))
        prefer = plan.lam > 1e-9 * scale
        ineq = plan.task.inequalities()
        sel = ineq.k == N if terminal_only else np.ones(len(ineq), bool)
        draws, stds = s.uncertain_entries()
        tgt, idx, did = [], [], []
        for d, group in enumerate(draws):
            for e in group:
                t = {"C": 0, "F": 1, "h": 2}[e[0]]
                shape = {0: s.C.shape, 1: s.F.shape, 2: s.h.shape}[t]
                tgt.append(t)
                idx.append(int(np.ravel_multi_index(e[1:], shape)))
                did.append(d)
        return cls(system=s, u=np.asarray(plan.u, float), x0=plan.task.x0.copy(), shift=shift, prefer=prefer,
                   a=ineq.a[sel], b=ineq.b[sel], k=ineq.k[sel], names=tuple(np.array(ineq.names)[sel]),
                   Lw=_factor(s.W), Lv=_factor(s.V),
                   draw_target=np.array(tgt, int), draw_index=np.array(idx, int), draw_std=stds,
                   draw_id=np.array(did, int), n_draws=len(draws), per_step_params=per_step_params,
                   center=None if getattr(plan, "x", None) is None else np.array(plan.x, dtype=float))

    @property
    def N(self) -> int:
        """Horizon."""
        return int(self.u.shape[0])

    @functools.cached_property
    def center_or_zero(self) -> np.ndarray:
        """:attr:`center` as a contiguous (N + 1, nx) array (zeros without one)."""
        c = np.zeros((self.N + 1, self.system.nx)) if self.center is None else self.center
        return np.ascontiguousarray(c, dtype=np.float64)

    def draw(self, seed: int | np.random.SeedSequence, block: int, size: int) -> dict[str, np.ndarray]:
        """The random numbers of one block, in the documented order (params, w, v)."""
        entropy = seed.entropy if isinstance(seed, np.random.SeedSequence) else int(seed)
        key = (tuple(seed.spawn_key) if isinstance(seed, np.random.SeedSequence) else ()) + (int(block),)
        from sdlcs.evaluation.kernels import standard_normals

        N = self.N
        pshape = (size, N, self.n_draws) if self.per_step_params else (size, self.n_draws)
        wshape = (N, size, self.Lw.shape[1])
        vshape = (N, size, self.Lv.shape[1])
        n1, n2 = int(np.prod(pshape)), int(np.prod(wshape))
        z = standard_normals(np.random.SeedSequence(entropy, spawn_key=key), n1 + n2 + int(np.prod(vshape)))
        return {"xi": z[:n1].reshape(pshape), "w": z[n1:n1 + n2].reshape(wshape), "v": z[n1 + n2:].reshape(vshape)}

    @functools.cached_property
    def kernels_prepared(self) -> set[tuple[bool, bool]]:
        """The ``(store_x, store_lam)`` variants of the kernel prepared for this model (see ``_prepare_kernel``)."""
        return set()

    @functools.cached_property
    def kernel_data(self) -> dict[str, Any]:
        """The arrays of the compiled kernel (:mod:`sdlcs.evaluation.kernels`), built once per model."""
        from sdlcs.evaluation.kernels import basis_tables, dependent_blocks

        s = self.system
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        N, nc = self.N, s.nc
        kk, members, off = basis_tables(nc)
        order = np.argsort(self.k, kind="stable")
        istart = np.zeros(N + 2, np.int64)
        np.cumsum(np.bincount(self.k, minlength=N + 1)[:N + 1], out=istart[1:])
        bits = (self.prefer.astype(np.int64) << np.arange(nc, dtype=np.int64)).sum(axis=1)
        data = {
            "A": f64(s.A), "Bu": f64(matvec_lr(s.B, self.u)), "C": f64(s.C), "g": f64(s.g), "D": f64(s.D),
            "Eu": f64(matvec_lr(s.E, self.u)), "F": f64(s.F), "h": f64(s.h), "x0": f64(self.x0),
            "shift": f64(self.shift), "prefer": np.ascontiguousarray(bits, np.int64),
            "Lw": f64(self.Lw), "Lv": f64(self.Lv),
            "tgt": np.ascontiguousarray(self.draw_target, np.int64),
            "idx": np.ascontiguousarray(self.draw_index, np.int64), "std": f64(self.draw_std),
            "did": np.ascontiguousarray(self.draw_id, np.int64),
            "f_rand": bool(np.any(self.draw_target == 1)), "c_rand": bool(np.any(self.draw_target == 0)),
            "kk": kk, "members": members, "off": off,
            "dep": dependent_blocks(nc, self.draw_index[self.draw_target == 1]),
            "crows": np.flatnonzero(np.any(s.C != 0.0, axis=1)).astype(np.int64),
            "ia": f64(self.a.reshape(-1, s.nx)),
            "ithr": f64(self.b + _VIOL_TOL * np.maximum(1.0, np.abs(self.b))),
            "istart": istart, "ilist": np.ascontiguousarray(order, np.int64),
            **_patterns([s.A, s.D, ((s.C != 0) | (self._std_mask(0) != 0)).astype(float), self.Lw, self.Lv,
                         self.a.reshape(-1, s.nx), ((s.F != 0) | (self._std_mask(1) != 0)).astype(float)]),
        }
        # Every array writeable (the kernel writes none of them): a pickled copy, as a --jobs
        # worker gets, is writeable, and numba types a read-only array apart, so a worker would
        # otherwise load (or, on a first run, compile) a second specialisation of every kernel.
        return {k: v.copy() if isinstance(v, np.ndarray) and not v.flags.writeable else v for k, v in data.items()}

    def _std_mask(self, target: int) -> np.ndarray:
        """Indicator (shape of C, F or h) of the sampled entries of one target (0 C, 1 F, 2 h)."""
        s = self.system
        shape = {0: s.C.shape, 1: s.F.shape, 2: s.h.shape}[target]
        out = np.zeros(int(np.prod(shape)))
        out[self.draw_index[self.draw_target == target]] = 1.0
        return out.reshape(shape)

    def params(self, xi: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray]:
        """Per-sample C (S, nx, nc) or None, F (S, nc, nc) or None, and h (S, nc)."""
        s = self.system
        S = xi.shape[0]
        C = F = None
        h = np.broadcast_to(s.h, (S, s.nc)).copy()
        if self.n_draws == 0:
            return C, F, h
        val = xi[:, self.draw_id] * self.draw_std[None, :]
        if np.any(self.draw_target == 0):
            C = np.broadcast_to(s.C, (S, *s.C.shape)).copy().reshape(S, -1)
            m = self.draw_target == 0
            C[:, self.draw_index[m]] += val[:, m]
            C = C.reshape(S, *s.C.shape)
        if np.any(self.draw_target == 1):
            F = np.broadcast_to(s.F, (S, *s.F.shape)).copy().reshape(S, -1)
            m = self.draw_target == 1
            F[:, self.draw_index[m]] += val[:, m]
            F = F.reshape(S, *s.F.shape)
        m = self.draw_target == 2
        if np.any(m):
            h[:, self.draw_index[m]] += val[:, m]
        return C, F, h


ENGINES = ("auto", "fused", "reference")


def _patterns(mats: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
    """CSR patterns (row pointers into one column array) of the non-zeros of each matrix.

    An all-zero inequality row (the last matrix) keeps all its columns, so that a NaN state
    still gives NaN there.
    """
    R = max(m.shape[0] for m in mats)
    ptr = np.zeros((len(mats), R + 1), np.int64)
    cols: list[int] = []
    for t, m in enumerate(mats):
        for i in range(m.shape[0]):
            nz = np.flatnonzero(m[i] != 0.0)
            if nz.size == 0:
                nz = np.arange(m.shape[1]) if t == 5 else nz
            ptr[t, i] = len(cols)
            cols.extend(int(j) for j in nz)
            ptr[t, i + 1] = len(cols)
        ptr[t, m.shape[0] + 1:] = len(cols)
    return {"pat_p": ptr, "pat_j": np.array(cols, dtype=np.int64)}


def rollout_block(model: RolloutModel, rnd: dict[str, np.ndarray], keep_lcp: bool = False,
                  engine: str = "auto") -> dict[str, np.ndarray]:
    """Roll out one block of samples with the exact LCP at every step.

    ``engine="auto"`` (or ``"fused"``) runs the compiled kernel of :mod:`sdlcs.evaluation.kernels`,
    ``"reference"`` the general path (one :func:`sdlcs.evaluation.step.lcs_step` per step: a
    :func:`sdlcs.evaluation.lcp.solve_lcp_batch` call and NumPy dynamics); both give
    bit-identical results on the same random numbers.  With more than ``lcp.AUTO_ENUM_N``
    contacts (where the LCP solver switches from enumeration to Lemke) ``"auto"`` takes the
    general path.  A sample whose q or state becomes non-finite
    (a diverging rollout) is counted as unsolved.

    Returns
    -------
    dict with ``x`` (S, N+1, nx), ``lam`` (S, N, nc), ``unsolved`` (S,) bool, ``choices``
    (S,) number of steps with several LCP solutions, ``ambiguous`` (S,) steps where they
    differ in Cλ, and the worst certificate values ``lam_min``, ``w_min``, ``comp_max``;
    the fused engine adds ``fallback`` (S,) bool, the samples it left to the general path.
    """
    if engine not in ENGINES:
        raise TaskError(f"engine must be one of {ENGINES}, got {engine!r}")
    if not _use_kernel(model, engine):
        return _rollout_reference(model, rnd)
    _prepare_kernel(model, True, True)
    out = _rollout_fused(model, rnd, store_x=True, store_lam=True)
    return {k: out[k] for k in ("x", "lam", "unsolved", "choices", "ambiguous", "lam_min", "w_min", "comp_max",
                                "fallback")}


def _use_kernel(model: RolloutModel, engine: str) -> bool:
    """Whether the compiled kernel rolls out this model.

    It enumerates, as :func:`~sdlcs.evaluation.lcp.solve_lcp_batch` does for n <= ``AUTO_ENUM_N``; with
    more contacts that function uses Lemke's method, and so does the general path here.
    """
    if engine == "reference":
        return False
    if model.system.nc > AUTO_ENUM_N:
        if engine == "fused":
            raise TaskError(f"engine='fused' enumerates the LCP and needs nc <= {AUTO_ENUM_N}, "
                            f"got nc={model.system.nc}; use engine='auto'")
        return False
    return True


def _rollout_reference(model: RolloutModel, rnd: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The general path: one :func:`~sdlcs.evaluation.step.lcs_step` per step over the block.

    Each step is one batched LCP solve with NumPy dynamics; a diverging sample is unsolved
    and not rolled on (NaN states), not an error.
    """
    s = model.system
    N, nx, nc = model.N, s.nx, s.nc
    S = rnd["w"].shape[1]
    x = np.empty((S, N + 1, nx))
    lam_all = np.zeros((S, N, nc))
    x[:, 0] = model.x0
    unsolved = np.zeros(S, bool)
    choices = np.zeros(S, np.int32)
    ambiguous = np.zeros(S, np.int32)
    lam_min = np.full(S, np.inf)
    w_min = np.full(S, np.inf)
    comp_max = np.zeros(S)
    basis = np.full(S, -1, dtype=np.int64)
    dead = np.zeros(S, bool)
    xi = rnd["xi"]
    if not model.per_step_params:
        Cs, Fs, hs = model.params(xi)
    for k in range(N):
        if model.per_step_params:
            Cs, Fs, hs = model.params(xi[:, k])
        st = lcs_step(s, x[:, k], model.u[k], h=hs, F=Fs, C=Cs, shift=model.shift[k],
                      v=matvec_lr(model.Lv, rnd["v"][k]) if model.Lv.shape[1] else None,
                      w=matvec_lr(model.Lw, rnd["w"][k]) if model.Lw.shape[1] else None,
                      warm=basis, prefer=model.prefer[k], dead=dead)
        ok, res = st.ok, st.lcp
        basis, dead = st.basis, st.dead
        unsolved |= st.unsolved
        choices += (res.n_solutions > 1) & ok
        ambiguous += res.ambiguous_Clam & ok
        lam_min = np.minimum(lam_min, np.where(ok, res.lam_min, np.inf))
        w_min = np.minimum(w_min, np.where(ok, res.w_min, np.inf))
        comp_max = np.maximum(comp_max, np.where(ok, res.comp_max, 0.0))
        lam_all[:, k] = st.lam
        x[:, k + 1] = st.x
    return {"x": x, "lam": lam_all, "unsolved": unsolved, "choices": choices, "ambiguous": ambiguous,
            "lam_min": lam_min, "w_min": w_min, "comp_max": comp_max}


def _rollout_args(model: RolloutModel, rnd: dict[str, np.ndarray], store_x: bool,
                  store_lam: bool) -> tuple[tuple, dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """The arguments of :func:`~sdlcs.evaluation.kernels.rollout_kernel` for one block.

    Returns the argument tuple, the per-sample and partial-sum outputs it writes, and the
    stored states and λ (empty unless asked for).
    """
    from sdlcs.evaluation import kernels

    K = model.kernel_data
    N, nx, nc = model.N, model.system.nx, model.system.nc
    L = K["ia"].shape[0]
    xi = np.ascontiguousarray(rnd["xi"], dtype=float)
    S = rnd["w"].shape[1]
    xi = xi.reshape(S, N if model.per_step_params else 1, -1)
    wn = np.ascontiguousarray(rnd["w"], dtype=float)
    vn = np.ascontiguousarray(rnd["v"], dtype=float)
    x = np.empty((S, N + 1, nx)) if store_x else np.empty((0, 0, 0))
    lam = np.zeros((S, N, nc)) if store_lam else np.empty((0, 0, 0))
    o = {"unsolved": np.empty(S, np.bool_), "choices": np.empty(S, np.int32), "ambiguous": np.empty(S, np.int32),
         "lam_min": np.empty(S), "w_min": np.empty(S), "comp_max": np.empty(S), "fallback": np.empty(S, np.bool_),
         "per_ineq": np.zeros(L, np.int64), "first_k": np.empty(S, np.int64), "first_l": np.empty(S, np.int64),
         "bad": np.empty(S, np.bool_), "sum_x": np.zeros((N + 1, nx)), "sum_d": np.zeros((N + 1, nx)),
         "sum_dd": np.zeros((N + 1, nx, nx))}
    per_step, f_rand, c_rand, sx, sl = kernels.rollout_switches(model.per_step_params, K["f_rand"], K["c_rand"],
                                                                store_x, store_lam)
    args = (
        K["A"], K["Bu"], K["C"], K["g"], K["D"], K["Eu"], K["F"], K["h"], K["x0"], K["shift"], K["prefer"],
        K["Lw"], K["Lv"], K["tgt"], K["idx"], K["std"], K["did"], per_step, f_rand, c_rand,
        K["dep"], K["crows"], xi, wn, vn if K["Lv"].shape[1] else None, K["kk"], K["members"], K["off"], 1e-9,
        kernels.RANK_TOL, K["ia"], K["ithr"], K["istart"], K["ilist"], K["pat_p"], K["pat_j"], sx, x, sl, lam,
        o["unsolved"], o["choices"], o["ambiguous"], o["lam_min"], o["w_min"], o["comp_max"], o["fallback"],
        o["per_ineq"], o["first_k"], o["first_l"], o["bad"], model.center_or_zero, o["sum_x"], o["sum_d"],
        o["sum_dd"])
    return args, o, x, lam


def _prepare_kernel(model: RolloutModel, store_x: bool, store_lam: bool) -> None:
    """Before the first block of a cold run: compile the rollout's kernels on two cores.

    Called before the block's random numbers are drawn, so that their generator is
    compiled beside the rest; a no-op once the kernel is compiled or cached.
    """
    from sdlcs.evaluation import kernels

    if (store_x, store_lam) in model.kernels_prepared:  # a model's kernel types never change: asked once
        return
    one = {"xi": np.zeros((1, model.N, model.n_draws) if model.per_step_params else (1, model.n_draws)),
           "w": np.zeros((model.N, 1, model.Lw.shape[1])), "v": np.zeros((model.N, 1, model.Lv.shape[1]))}
    kernels.prepare_rollout(_rollout_args(model, one, store_x, store_lam)[0], normals=True)
    model.kernels_prepared.add((store_x, store_lam))


def _rollout_fused(model: RolloutModel, rnd: dict[str, np.ndarray], store_x: bool,
                   store_lam: bool) -> dict[str, Any]:
    """The compiled kernel over one block, the block's partial sums included.

    Samples the kernel leaves undecided (``fallback``) are rolled out by the general path
    and then added to the partial sums, in sample order after all the others.
    """
    from sdlcs.evaluation import kernels

    K = model.kernel_data
    args, o, x, lam = _rollout_args(model, rnd, store_x, store_lam)  # the callers ran _prepare_kernel
    kernels.rollout_kernel(*args)
    fb = np.flatnonzero(o["fallback"])
    if fb.size:
        log.debug("rollout: %d sample(s) of the block left to the general path", fb.size)
        sub = {"xi": rnd["xi"][fb], "w": rnd["w"][:, fb], "v": rnd["v"][:, fb]}
        ref = _rollout_reference(model, sub)
        for key in ("unsolved", "choices", "ambiguous", "lam_min", "w_min", "comp_max"):
            o[key][fb] = ref[key]
        if store_x:
            x[fb] = ref["x"]
        if store_lam:
            lam[fb] = ref["lam"]
        for j, smp in enumerate(fb):
            fk, fl = kernels.sample_stats(np.ascontiguousarray(ref["x"][j]), K["ia"], K["ithr"], K["istart"],
                                           K["ilist"], K["pat_p"][5], K["pat_j"], o["per_ineq"],
                                           model.center_or_zero, o["sum_x"], o["sum_d"], o["sum_dd"])
            o["first_k"][smp], o["first_l"][smp] = fk, fl
            o["bad"][smp] = bool(ref["unsolved"][j]) or fk >= 0
    kernels.finish_sums(o["sum_dd"])
    if store_x:
        o["x"] = x
    if store_lam:
        o["lam"] = lam
    return o


def _violations(model: RolloutModel, x: np.ndarray) -> np.ndarray:
    """(S, L) bool: inequality l fails at its step."""
    vals = np.einsum("slj,lj->sl", x[:, model.k, :], model.a)
    return vals > model.b + _VIOL_TOL * np.maximum(1.0, np.abs(model.b))


def _block_stats(model: RolloutModel, seed: Any, block: int, size: int, keep: bool,
                 engine: str = "auto") -> dict[str, Any]:
    fused = _use_kernel(model, engine)
    if fused:
        _prepare_kernel(model, keep, False)  # before the draw: the generator compiles beside the rest
    rnd = model.draw(seed, block, size)
    L = model.a.shape[0]
    if fused:
        # the kernel checks the inequalities and adds the partial sums itself
        o = _rollout_fused(model, rnd, store_x=keep, store_lam=False)
        fk, fl = o["first_k"], o["first_l"]
        res = {
            "n": size, "violations": int(o["bad"].sum()), "per_ineq": o["per_ineq"],
            "first_counts": np.bincount(fl[fl >= 0], minlength=L).astype(np.int64),
            "step_counts": np.bincount(fk[fk >= 0], minlength=model.N + 1).astype(np.int64),
            "unsolved": int(o["unsolved"].sum()), "choices": int(o["choices"].sum()),
            "choice_samples": int((o["choices"] > 0).sum()), "ambiguous": int(o["ambiguous"].sum()),
            "ambiguous_samples": int((o["ambiguous"] > 0).sum()),
            "lam_min": float(o["lam_min"].min(initial=np.inf)), "w_min": float(o["w_min"].min(initial=np.inf)),
            "comp_max": float(o["comp_max"].max(initial=0.0)), "sum_x": o["sum_x"], "sum_d": o["sum_d"],
            "sum_dd": o["sum_dd"],
        }
        if keep:
            res["x"] = o["x"]
            res["first_k"] = fk
            res["first_l"] = fl
        return res
    out = rollout_block(model, rnd, engine="reference")
    return trajectory_stats(model, out["x"], out["unsolved"], keep, out)


def trajectory_stats(model: RolloutModel, x: np.ndarray, unsolved: np.ndarray, keep: bool = False,
                     lcp: dict[str, Any] | None = None) -> dict[str, Any]:
    """The partial sums of one block from its trajectories ``x`` (S, N+1, nx), for :func:`combine`.

    ``unsolved`` (S,) marks samples counted as violations whatever their states; ``lcp``
    holds the LCP diagnostics of the block (``choices``, ``ambiguous``, the certificate
    values), absent for a simulator without an LCP.
    """
    size = x.shape[0]
    L = model.a.shape[0]
    out = lcp if lcp is not None else {"choices": np.zeros(size, np.int64), "ambiguous": np.zeros(size, np.int64),
                                       "lam_min": np.full(size, np.inf), "w_min": np.full(size, np.inf),
                                       "comp_max": np.zeros(size)}
    viol = _violations(model, x)
    bad = viol.any(axis=1) | unsolved
    # first failure: the earliest step, then the first inequality in task order at that step
    kk = np.where(viol, model.k[None, :], np.iinfo(np.int64).max)
    first_k = kk.min(axis=1)
    first_l = np.where(viol & (kk == first_k[:, None]), np.arange(L)[None, :], L).min(axis=1)
    first_l = np.where(viol.any(axis=1), first_l, -1)
    first_k = np.where(viol.any(axis=1), first_k, -1)
    res = {
        "n": size, "violations": int(bad.sum()), "per_ineq": viol.sum(axis=0).astype(np.int64),
        "first_counts": np.bincount(first_l[first_l >= 0], minlength=L).astype(np.int64),
        "step_counts": np.bincount(first_k[first_k >= 0], minlength=model.N + 1).astype(np.int64),
        "unsolved": int(np.sum(unsolved)), "choices": int(out["choices"].sum()),
        "choice_samples": int((out["choices"] > 0).sum()), "ambiguous": int(out["ambiguous"].sum()),
        "ambiguous_samples": int((out["ambiguous"] > 0).sum()),
        "lam_min": float(out["lam_min"].min(initial=np.inf)), "w_min": float(out["w_min"].min(initial=np.inf)),
        "comp_max": float(out["comp_max"].max(initial=0.0)),
        "sum_x": x.sum(axis=0), **deviation_sums(x, model.center_or_zero),
    }
    if keep:
        res["x"] = x
        res["first_k"] = first_k
        res["first_l"] = first_l
    return res


def _run_blocks(args: tuple) -> list[dict[str, Any]]:
    model, seed, blocks, keep = args
    return [_block_stats(model, seed, b, n, keep) for b, n in blocks]


def deviation_sums(x: np.ndarray, center: np.ndarray) -> dict[str, np.ndarray]:
    """``sum_d = Σ_s (x_s − c)`` and ``sum_dd = Σ_s (x_s − c)(x_s − c)'`` at every step.

    ``x`` is (S, N + 1, nx), ``c`` (N + 1, nx); these are what the rollout kernel adds up
    (:func:`sdlcs.evaluation.kernels.sample_stats`), here for the general path.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging sample: its inf/NaN shows in cov
        d = x - center
        return {"sum_d": d.sum(axis=0), "sum_dd": np.einsum("ski,skj->kij", d, d)}


def block_moments(n: int, sum_d: np.ndarray, sum_dd: np.ndarray) -> dict[str, np.ndarray]:
    """The mean deviation and the centred second moments of a block, from its sums about a fixed centre c.

    Parameters
    ----------
    n : int
        Samples in the block.
    sum_d, sum_dd : ndarray (N + 1, nx), (N + 1, nx, nx)
        ``Σ_s (x_s − c)`` and ``Σ_s (x_s − c)(x_s − c)'`` (:func:`deviation_sums`), with
        the same c for every block: the plan's x̄, near the mean, so the deviations are
        small and no digits of a small spread are lost to a large mean (the shifted-data
        method; summing raw ``x x'`` and subtracting ``n x̄ x̄'`` loses them, and can turn
        a variance negative).

    Returns
    -------
    dict
        ``mean_b``, the block's mean deviation from c, and ``m2``, ``Σ_s (x_s − mean)(x_s −
        mean)'``, for :func:`merge_moments`.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        mean = sum_d / n
        return {"mean_b": mean, "m2": sum_dd - n * (mean[..., :, None] * mean[..., None, :])}


def merge_moments(n_a: int, mean_a: np.ndarray, m2_a: np.ndarray, n_b: int, mean_b: np.ndarray,
                  m2_b: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """Merge the (count, mean, centred second moments) of two sets of samples (Chan, Golub and LeVeque).

    ``M2 = M2_a + M2_b + δ δ' n_a n_b / n`` with ``δ = mean_b − mean_a``, the pairwise update
    of T. F. Chan, G. H. Golub, R. J. LeVeque, "Updating formulae and a pairwise algorithm
    for computing sample variances" (1979); with one sample in ``b`` it is Welford's update.
    Every term of a diagonal is a sum of squares, so a merged variance is never negative.
    The arrays have any shape with the last two axes the covariance's (means: last axis).
    """
    n = n_a + n_b
    if n_a == 0:
        return n_b, mean_b.copy(), m2_b.copy()
    if n_b == 0:
        return n_a, mean_a.copy(), m2_a.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        delta = mean_b - mean_a
        mean = mean_a + delta * (n_b / n)
        m2 = m2_a + m2_b + (delta[..., :, None] * delta[..., None, :]) * (n_a * n_b / n)
    return n, mean, m2


class _Blocks(collections.abc.Sequence):
    """The chunks of an evaluation, made when they are asked for (a list of them all can take gigabytes)."""

    def __init__(self, model: RolloutModel, seed: Any, samples: int, chunk_blocks: int, keep: bool) -> None:
        self.model, self.seed, self.samples, self.chunk, self.keep = model, seed, samples, chunk_blocks, keep
        self.nblocks = -(-samples // BLOCK)

    def __len__(self) -> int:
        return -(-self.nblocks // self.chunk)

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i %= len(self)
        blocks = [(b, min(BLOCK, self.samples - b * BLOCK))
                  for b in range(i * self.chunk, min((i + 1) * self.chunk, self.nblocks))]
        return (self.model, self.seed, blocks, self.keep)


class _Fold:
    """The partial results of the blocks, added in block order as the chunks arrive (any order).

    A chunk's results are folded as soon as every chunk before it is in, and then emptied,
    so memory holds only the chunks that came early (and the trajectories, when kept).
    Counts and ``sum_x`` are added in block order exactly as before, so they (and the mean)
    are bit-for-bit those of any chunking and any number of workers; the covariance is
    merged by :func:`merge_moments`, in block order too.
    """

    _SUMS = ("violations", "per_ineq", "first_counts", "step_counts", "unsolved", "choices", "choice_samples",
             "ambiguous", "ambiguous_samples", "sum_x", "sum_d", "sum_dd")

    def __init__(self, keep: bool) -> None:
        self.keep = keep
        self.tot: dict[str, Any] = {}
        self.moments: tuple[int, Any, Any] = (0, None, None)
        self.cert = {"lam_min": np.inf, "w_min": np.inf, "comp_max": 0.0}
        self.kept: dict[str, list[np.ndarray]] = {"x": [], "first_k": [], "first_l": []}
        self.next = 0
        self.early: dict[int, list[dict[str, Any]]] = {}
        self.seen: set[int] = set()

    def arrive(self, i: int, res: list[dict[str, Any]]) -> None:
        if i in self.seen:
            return
        self.seen.add(i)
        self.early[i] = res
        while self.next in self.early:
            chunk = self.early.pop(self.next)
            for r in chunk:
                self._add(r)
            chunk.clear()  # the stored results of run_units are these lists: free them now
            self.next += 1

    def _add(self, r: dict[str, Any]) -> None:
        for key in self._SUMS:
            self.tot[key] = r[key] if key not in self.tot else self.tot[key] + r[key]
        b = block_moments(r["n"], r["sum_d"], r["sum_dd"])
        n, mean, m2 = self.moments
        self.moments = (r["n"], b["mean_b"], b["m2"]) if n == 0 else merge_moments(n, mean, m2, r["n"], b["mean_b"],
                                                                                      b["m2"])
        self.cert = {"lam_min": min(self.cert["lam_min"], r["lam_min"]), "w_min": min(self.cert["w_min"], r["w_min"]),
                     "comp_max": max(self.cert["comp_max"], r["comp_max"])}
        if self.keep:
            for key in self.kept:
                self.kept[key].append(r[key])


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The Monte Carlo verdict on a plan.

    Attributes
    ----------
    samples, seed, replay, per_step_params, confidence
        What was run.
    violations : int
        Samples with at least one failed inequality (or an unsolved LCP).
    rate, ci_low, ci_high : float
        Violation rate and its exact Clopper-Pearson interval at ``confidence``.
    delta : float
        The plan's Δ, for comparison.
    per_inequality : ndarray (L,)
        Fraction of samples failing each one-sided inequality (at its step).
    first_failure : ndarray (L,)
        Fraction of samples whose first failure was that inequality.
    per_step : ndarray (N + 1,)
        Fraction of samples whose first failure was at that step.
    inequality_names : tuple of str
    terminal_only : bool
        Whether only the terminal inequalities counted.
    lcp_unsolved, lcp_choices, lcp_choice_samples, lcp_ambiguous, lcp_ambiguous_samples : int
        LCP diagnostics: samples with an unsolved LCP; sample-steps (and samples) where
        several solutions existed; those where they differed in Cλ.
    certificate : dict
        Worst ``lam_min``, ``w_min`` and ``comp_max`` over all solved LCPs.
    mean, cov : ndarray (N + 1, nx), (N + 1, nx, nx)
        Empirical mean and covariance of x_k.
    plan_mean, plan_cov : ndarray
        The plan's x̄ and Σ_x, for comparison.
    elapsed, samples_per_second : float
    trajectories : ndarray (samples, N + 1, nx) or None
    first_k, first_l : ndarray or None
        Per-sample first failure (step, inequality), -1 for none, when trajectories are kept.
    plan_summary : dict
    """

    samples: int
    seed: int
    replay: str
    per_step_params: bool
    confidence: float
    violations: int
    rate: float
    ci_low: float
    ci_high: float
    delta: float
    per_inequality: np.ndarray
    first_failure: np.ndarray
    per_step: np.ndarray
    inequality_names: tuple[str, ...]
    terminal_only: bool
    lcp_unsolved: int
    lcp_choices: int
    lcp_choice_samples: int
    lcp_ambiguous: int
    lcp_ambiguous_samples: int
    certificate: dict[str, float]
    mean: np.ndarray
    cov: np.ndarray
    plan_mean: np.ndarray
    plan_cov: np.ndarray
    elapsed: float
    samples_per_second: float
    trajectories: np.ndarray | None = None
    first_k: np.ndarray | None = None
    first_l: np.ndarray | None = None
    plan_summary: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Scalars for tables and ``--json``."""
        return {"violation_rate": self.rate, "ci_low": self.ci_low, "ci_high": self.ci_high,
                "confidence": self.confidence, "violations": self.violations, "samples": self.samples,
                "seed": self.seed, "replay": self.replay, "per_step_params": self.per_step_params,
                "terminal_only": self.terminal_only,
                "delta": self.delta, "samples_per_second": self.samples_per_second, "elapsed": self.elapsed,
                "lcp_unsolved": self.lcp_unsolved, "lcp_choices": self.lcp_choices,
                "lcp_choice_samples": self.lcp_choice_samples, "lcp_ambiguous": self.lcp_ambiguous,
                "lcp_ambiguous_samples": self.lcp_ambiguous_samples, **{f"lcp_{k}": v for k, v in self.certificate.items()}}

    def __repr__(self) -> str:
        return (f"Evaluation({self.replay}, samples={self.samples}, rate={self.rate:.4g} "
                f"[{self.ci_low:.4g}, {self.ci_high:.4g}] at {self.confidence:.0%}, Δ={self.delta:g})")

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><th style='text-align:left'>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                       for k, v in self.summary().items())
        return f"<table><caption>sdlcs Evaluation</caption>{rows}</table>"

    _ARRAYS = ("per_inequality", "first_failure", "per_step", "mean", "cov", "plan_mean", "plan_cov")

    def save(self, path: str | Path) -> Path:
        """Write ``.npz`` + ``.json`` (trajectories included when kept)."""
        arrays = {k: np.asarray(getattr(self, k)) for k in self._ARRAYS}
        for k in ("trajectories", "first_k", "first_l"):
            if getattr(self, k) is not None:
                arrays[k] = getattr(self, k)
        man = {"kind": "sdlcs.evaluation", "format": EVAL_FORMAT, **self.summary(),
               "inequality_names": list(self.inequality_names), "certificate": self.certificate,
               "plan": self.plan_summary}
        return save_npz(path, arrays, man)

    @classmethod
    def load(cls, path: str | Path) -> "Evaluation":
        """Read an evaluation written by :meth:`save`, and check that it is one.

        The manifest (and the ``.json`` beside the ``.npz``) is checked field by field, and
        the arrays against each other: the horizon and the states from ``mean``, the
        inequalities from ``inequality_names``, the samples from the manifest.

        Raises
        ------
        PlanFileError
            Missing or corrupt file, another format version, a manifest that is incomplete
            or disagrees with the arrays.
        """
        from sdlcs.io.manifests import EvaluationManifest, validate_manifest

        arrays, m = load_npz(path, "evaluation", EVAL_FORMAT, "create one with 'sdlcs evaluate PLAN.npz --out FILE'")
        name = repr(str(path))
        em = validate_manifest(m, EvaluationManifest, name)
        corrupt = "; the file is corrupt or was edited"
        missing = [k for k in cls._ARRAYS if k not in arrays]
        if missing:
            raise PlanFileError(f"{name}: lacks the arrays {missing}; the file is truncated or corrupt")
        if arrays["mean"].ndim != 2 or arrays["mean"].shape[0] < 2:
            raise PlanFileError(f"{name}: the array mean is {arrays['mean'].shape}, not (N+1)×nx{corrupt}")
        n1, nx = arrays["mean"].shape
        S, L = em.samples, len(em.inequality_names)
        want = {"per_inequality": (L,), "first_failure": (L,), "per_step": (n1,), "mean": (n1, nx),
                "cov": (n1, nx, nx), "plan_mean": (n1, nx), "plan_cov": (n1, nx, nx), "trajectories": (S, n1, nx),
                "first_k": (S,), "first_l": (S,)}
        for key, shape in want.items():
            if key in arrays and arrays[key].shape != shape:
                raise PlanFileError(f"{name}: the array {key} is {arrays[key].shape}, but an evaluation of {S} "
                                    f"samples of a plan with N={n1 - 1} steps, nx={nx} and {L} inequalities has "
                                    f"{shape}{corrupt}")
        for key in ("per_inequality", "first_failure", "per_step"):
            a = arrays[key]
            if not (np.isfinite(a).all() and (a >= 0).all() and (a <= 1).all()):
                raise PlanFileError(f"{name}: the fractions {key} are not all in [0, 1]{corrupt}")
        if em.violations > S or em.violation_rate != em.violations / S:
            raise PlanFileError(f"{name}: the manifest's violations ({em.violations}) and violation_rate do not "
                                f"agree with its {S} samples{corrupt}")
        for key in ("plan_mean", "plan_cov"):
            if not np.isfinite(arrays[key]).all():
                raise PlanFileError(f"{name}: the array {key} is not finite{corrupt}")
        return cls(samples=S, seed=em.seed, replay=em.replay, per_step_params=em.per_step_params,
                   confidence=em.confidence, violations=em.violations, rate=em.violation_rate, ci_low=em.ci_low,
                   ci_high=em.ci_high, delta=em.delta, inequality_names=tuple(em.inequality_names),
                   terminal_only=em.terminal_only, lcp_unsolved=em.lcp_unsolved, lcp_choices=em.lcp_choices,
                   lcp_choice_samples=em.lcp_choice_samples, lcp_ambiguous=em.lcp_ambiguous,
                   lcp_ambiguous_samples=em.lcp_ambiguous_samples,
                   certificate=dict(em.certificate),
                   elapsed=em.elapsed, samples_per_second=em.samples_per_second or 0.0, plan_summary=em.plan,
                   **{k: arrays[k] for k in cls._ARRAYS}, trajectories=arrays.get("trajectories"),
                   first_k=arrays.get("first_k"), first_l=arrays.get("first_l"))


#: Most samples one evaluation draws (about a day at 1e5 samples/s); more is surely a typo.
MAX_SAMPLES = 10 ** 10
#: Most memory the kept trajectories of one evaluation may take (bytes).
MAX_TRAJECTORY_BYTES = 4 * 2 ** 30


def check_arguments(plan: Any, samples: Any, *, seed: Any = 0, confidence: Any = 0.95, jobs: Any = 1,
                    chunk_blocks: Any = 1, system: Any = None, keep_trajectories: bool = False,
                    where: str = "evaluate") -> None:
    """Raise an :class:`~sdlcs.errors.SdlcsError` for an argument of :func:`evaluate` that cannot be right.

    Checked before any work: the plan is a :class:`~sdlcs.plan.Plan`, ``samples`` an
    integer in 1..:data:`MAX_SAMPLES`, ``seed`` an integer in [0, SEED_MAX] or a ``SeedSequence``,
    ``confidence`` in (0, 1), ``jobs`` and ``chunk_blocks`` integers >= 1, ``system``
    None or an :class:`~sdlcs.model.system.SDLCS` of the plan's sizes, and the kept
    trajectories within :data:`MAX_TRAJECTORY_BYTES`.
    """
    from sdlcs.model.validate import check_type

    def integer(v: Any) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

    check_type("plan", plan, Plan, where=f"{where}: ", what="an sdlcs.Plan (from sdlcs.solve or Plan.load)")
    check_type("system", system, SDLCS, where=f"{where}: ", what="an sdlcs.SDLCS", optional=True)
    if not integer(samples) or samples < 1:
        raise TaskError(f"{where}: samples must be a positive integer, got {samples!r}")
    if samples > MAX_SAMPLES:
        raise TaskError(f"{where}: samples = {int(samples)} is more than the limit of {MAX_SAMPLES:.0e} for one "
                        "evaluation (at 1e5 samples/s that is more than a day); run several seeds and add the "
                        "counts instead")
    if not isinstance(seed, np.random.SeedSequence):
        check_seed(seed, f"{where}: seed")  # or a numpy SeedSequence
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float, np.floating)) or \
            not 0 < confidence < 1:
        raise TaskError(f"{where}: confidence must be a number in (0, 1), got {confidence!r}")
    for nm, v in (("jobs", jobs), ("chunk_blocks", chunk_blocks)):
        if not integer(v) or v < 1:
            raise TaskError(f"{where}: {nm} must be an integer >= 1, got {v!r}")
    if system is not None:
        mine, other = plan.system, system
        if (other.nx, other.nu, other.nc) != (mine.nx, mine.nu, mine.nc):
            raise TaskError(f"{where}: system {other.name!r} has nx={other.nx}, nu={other.nu}, nc={other.nc}, but the "
                            f"plan was made for {mine.name!r} with nx={mine.nx}, nu={mine.nu}, nc={mine.nc}; roll a "
                            "plan out against a system of the same sizes (a model-mismatch study changes its "
                            "parameters, not its states, inputs or contacts)")
    if keep_trajectories:
        need = int(samples) * (plan.N + 1) * plan.system.nx * 8
        if need > MAX_TRAJECTORY_BYTES:
            raise TaskError(f"{where}: keeping {int(samples)} trajectories takes {need / 2 ** 30:.3g} GiB, more than "
                            f"the limit of {MAX_TRAJECTORY_BYTES / 2 ** 30:g} GiB; keep fewer samples, or do not keep "
                            "the trajectories (the statistics do not need them)")


def evaluate(plan: Plan, samples: int = 1000, *, seed: int | np.random.SeedSequence = 0, replay: str = "exact",
             per_step_params: bool = False, confidence: float = 0.95, keep_trajectories: bool = False,
             chunk_blocks: int = 4, jobs: int = 1, scheduler: Any = None, system: SDLCS | None = None,
             terminal_only: bool = False, progress: Callable[[int, int], None] | None = None) -> Evaluation:
    """Monte Carlo evaluation of ``plan`` (see the module docstring).

    Parameters
    ----------
    plan : Plan
    samples : int
        Number of rollouts, at most :data:`MAX_SAMPLES`.
    seed : int or SeedSequence
        The only source of randomness: an integer in [0, 2e9]
        (:data:`sdlcs.model.validate.SEED_MAX`; a negative one is refused) or a SeedSequence.
    replay : {"exact", "eps-consistent"}
    per_step_params : bool
        Draw C, F, h at every step instead of once per trajectory.
    confidence : float
        Level of the Clopper-Pearson interval.
    keep_trajectories : bool
        Keep every sampled trajectory (memory: samples × (N+1) × nx × 8 bytes, at most
        :data:`MAX_TRAJECTORY_BYTES`).
    chunk_blocks : int
        Blocks of :data:`BLOCK` samples handed to a worker at once (does not change results).
    jobs : int
        Local worker processes (does not change results).
    scheduler : str or dask.distributed.Client, optional
        Run the chunks on a Dask cluster instead (does not change results).
    system : SDLCS, optional
        Roll out against another system than the one planned for (model mismatch studies);
        it must have the plan's numbers of states, inputs and contacts.
    terminal_only : bool
        Count only the terminal inequalities (k = N), the paper's rule for the baselines.
    progress : callable(done, total), optional
        Called after every chunk.

    Notes
    -----
    The chunks are made as they are handed out and their partial results are added up as
    they arrive, so memory does not grow with ``samples`` (except for kept trajectories).
    ``mean`` and all counts are sums in block order; ``cov`` merges each block's centred
    second moments in block order (:func:`merge_moments`), so it is as reproducible and
    never has a negative variance.

    Raises
    ------
    TaskError, ModelTypeError
        For an argument that cannot be right (:func:`check_arguments`), before any work.
    """
    check_arguments(plan, samples, seed=seed, confidence=confidence, jobs=jobs, chunk_blocks=chunk_blocks,
                    system=system, keep_trajectories=keep_trajectories)
    samples, jobs, chunk_blocks = int(samples), int(jobs), int(chunk_blocks)
    model = RolloutModel.from_plan(plan, replay, per_step_params, system, terminal_only)
    seed_v: Any = seed if isinstance(seed, np.random.SeedSequence) else check_seed(seed)
    units = _Blocks(model, seed_v, samples, chunk_blocks, keep_trajectories)
    fold = _Fold(keep_trajectories)
    t0 = time.perf_counter()
    done = [0]

    def arrived(i: int, res: list[dict[str, Any]]) -> None:
        done[0] += sum(r["n"] for r in res)
        fold.arrive(i, res)
        if progress:
            progress(done[0], samples)

    per_chunk = run_units(_run_blocks, units, jobs=jobs, scheduler=scheduler, on_result=arrived)
    for i, res in enumerate(per_chunk):  # whatever did not come through on_result
        fold.arrive(i, res)
    elapsed = time.perf_counter() - t0
    return _evaluation(plan, model, fold, samples, seed_v, replay, per_step_params, confidence, elapsed,
                       keep_trajectories, terminal_only)


def combine(plan: Plan, model: RolloutModel, results: Sequence[dict[str, Any]], samples: int, seed: Any,
            replay: str, per_step_params: bool, confidence: float, elapsed: float, keep: bool,
            terminal_only: bool = False) -> Evaluation:
    """The :class:`Evaluation` of per-block partial results (:func:`trajectory_stats`), in the order given.

    For a simulator other than the LCP rollouts (e.g. :mod:`sdlcs.drake`), which produces
    trajectories and hands their statistics here, so that its evaluation is computed
    exactly like :func:`evaluate`'s (same counts, same stable covariance merge).
    """
    fold = _Fold(keep)
    fold.arrive(0, list(results))
    return _evaluation(plan, model, fold, samples, seed, replay, per_step_params, confidence, elapsed, keep,
                       terminal_only)


#: A negative variance within this fraction of the summed squared deviations is rounding, and set to 0.
ROUNDING_VARIANCE = 1e-10


def _no_negative_variance(cov: np.ndarray, dd: np.ndarray) -> None:
    """Set to 0, in place, the variances that rounding alone made negative.

    A state without spread deviates from the plan's x̄ by the same b in every sample (the
    solver's tolerance, or 0), so its ``m2`` is ``Σ b² − n b²``: zero up to a few ulps of
    ``n b²``, of either sign.  A variance is set to 0 only if it is negative by less than
    :data:`ROUNDING_VARIANCE` times ``dd``, the summed squared deviations ``Σ (x − x̄)²``
    divided like it by ``n − 1`` (the scale of those ulps); anything more negative would
    be a bug and is left to show.
    """
    d = np.einsum("kii->ki", cov)  # a view of the diagonals
    with np.errstate(invalid="ignore"):
        tiny = (d < 0) & (-d <= ROUNDING_VARIANCE * dd)
    d[tiny] = 0.0


def _evaluation(plan: Plan, model: RolloutModel, fold: _Fold, samples: int, seed: Any, replay: str,
                per_step_params: bool, confidence: float, elapsed: float, keep: bool,
                terminal_only: bool = False) -> Evaluation:
    """The evaluation from the partial results, added in block order (so they do not depend on chunking)."""
    tot = fold.tot
    n = samples
    mean = tot["sum_x"] / n
    cov = fold.moments[2] / max(n - 1, 1)
    _no_negative_variance(cov, np.einsum("kii->ki", tot["sum_dd"]) / max(n - 1, 1))
    lo, hi = clopper_pearson(tot["violations"], n, confidence)
    seed_int = seed.entropy if isinstance(seed, np.random.SeedSequence) else int(seed)
    return Evaluation(
        samples=n, seed=int(seed_int), replay=replay, per_step_params=per_step_params, confidence=confidence,
        violations=int(tot["violations"]), rate=tot["violations"] / n, ci_low=lo, ci_high=hi, delta=plan.task.delta,
        per_inequality=tot["per_ineq"] / n, first_failure=tot["first_counts"] / n, per_step=tot["step_counts"] / n,
        inequality_names=model.names, terminal_only=terminal_only, lcp_unsolved=int(tot["unsolved"]),
        lcp_choices=int(tot["choices"]), lcp_choice_samples=int(tot["choice_samples"]),
        lcp_ambiguous=int(tot["ambiguous"]), lcp_ambiguous_samples=int(tot["ambiguous_samples"]),
        certificate=dict(fold.cert), mean=mean, cov=cov, plan_mean=plan.x, plan_cov=plan.Sigma_x, elapsed=elapsed,
        samples_per_second=n / max(elapsed, 1e-12),
        trajectories=np.concatenate(fold.kept["x"]) if keep else None,
        first_k=np.concatenate(fold.kept["first_k"]) if keep else None,
        first_l=np.concatenate(fold.kept["first_l"]) if keep else None,
        plan_summary=plan.summary())
