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

import html

import functools
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy.stats import binomtest

from sdlcs.io.npz import load_npz, save_npz
from sdlcs.errors import TaskError
from sdlcs.evaluation.lcp import AUTO_ENUM_N
from sdlcs.evaluation.parallel import run_units
from sdlcs.evaluation.step import lcs_step, matvec_lr
from sdlcs.plan import Plan, system_from_arrays
from sdlcs.model.system import SDLCS
from sdlcs.model.validate import check_seed

__all__ = ["BLOCK", "REPLAYS", "Evaluation", "evaluate", "clopper_pearson", "RolloutModel"]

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
                   draw_id=np.array(did, int), n_draws=len(draws), per_step_params=per_step_params)

    @property
    def N(self) -> int:
        """Horizon."""
        return int(self.u.shape[0])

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
        return {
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


def _rollout_fused(model: RolloutModel, rnd: dict[str, np.ndarray], store_x: bool,
                   store_lam: bool) -> dict[str, Any]:
    """The compiled kernel over one block, the block's partial sums included.

    Samples the kernel leaves undecided (``fallback``) are rolled out by the general path
    and then added to the partial sums, in sample order after all the others.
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
         "bad": np.empty(S, np.bool_), "sum_x": np.zeros((N + 1, nx)), "sum_xx": np.zeros((N + 1, nx, nx))}
    kernels.rollout_kernel(
        K["A"], K["Bu"], K["C"], K["g"], K["D"], K["Eu"], K["F"], K["h"], K["x0"], K["shift"], K["prefer"],
        K["Lw"], K["Lv"], K["tgt"], K["idx"], K["std"], K["did"], model.per_step_params, K["f_rand"], K["c_rand"],
        K["dep"], K["crows"], xi, wn, vn, K["kk"], K["members"], K["off"], 1e-9, kernels.RANK_TOL,
        K["ia"], K["ithr"], K["istart"], K["ilist"], K["pat_p"], K["pat_j"], store_x, x, store_lam, lam,
        o["unsolved"], o["choices"], o["ambiguous"], o["lam_min"], o["w_min"], o["comp_max"], o["fallback"],
        o["per_ineq"], o["first_k"], o["first_l"], o["bad"], o["sum_x"], o["sum_xx"])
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
                                           K["ilist"], K["pat_p"][5], K["pat_j"], o["per_ineq"], o["sum_x"],
                                           o["sum_xx"])
            o["first_k"][smp], o["first_l"][smp] = fk, fl
            o["bad"][smp] = bool(ref["unsolved"][j]) or fk >= 0
    kernels.finish_sums(o["sum_xx"])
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
    rnd = model.draw(seed, block, size)
    L = model.a.shape[0]
    if _use_kernel(model, engine):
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
            "comp_max": float(o["comp_max"].max(initial=0.0)), "sum_x": o["sum_x"], "sum_xx": o["sum_xx"],
        }
        if keep:
            res["x"] = o["x"]
            res["first_k"] = fk
            res["first_l"] = fl
        return res
    out = rollout_block(model, rnd, engine="reference")
    x = out["x"]
    viol = _violations(model, x)
    bad = viol.any(axis=1) | out["unsolved"]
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
        "unsolved": int(out["unsolved"].sum()), "choices": int(out["choices"].sum()),
        "choice_samples": int((out["choices"] > 0).sum()), "ambiguous": int(out["ambiguous"].sum()),
        "ambiguous_samples": int((out["ambiguous"] > 0).sum()),
        "lam_min": float(out["lam_min"].min(initial=np.inf)), "w_min": float(out["w_min"].min(initial=np.inf)),
        "comp_max": float(out["comp_max"].max(initial=0.0)),
        "sum_x": x.sum(axis=0), "sum_xx": np.einsum("ski,skj->kij", x, x),
    }
    if keep:
        res["x"] = x
        res["first_k"] = first_k
        res["first_l"] = first_l
    return res


def _run_blocks(args: tuple) -> list[dict[str, Any]]:
    model, seed, blocks, keep = args
    return [_block_stats(model, seed, b, n, keep) for b, n in blocks]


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
        """Read an evaluation written by :meth:`save`."""
        arrays, m = load_npz(path, "evaluation", EVAL_FORMAT, "create one with 'sdlcs evaluate PLAN.npz --out FILE'")
        return cls(samples=m["samples"], seed=m["seed"], replay=m["replay"], per_step_params=m["per_step_params"],
                   confidence=m["confidence"], violations=m["violations"], rate=m["violation_rate"],
                   ci_low=m["ci_low"], ci_high=m["ci_high"], delta=m["delta"],
                   inequality_names=tuple(m["inequality_names"]), terminal_only=m["terminal_only"], lcp_unsolved=m["lcp_unsolved"],
                   lcp_choices=m["lcp_choices"], lcp_choice_samples=m["lcp_choice_samples"],
                   lcp_ambiguous=m["lcp_ambiguous"], lcp_ambiguous_samples=m["lcp_ambiguous_samples"],
                   certificate=m["certificate"], elapsed=m["elapsed"], samples_per_second=m["samples_per_second"],
                   plan_summary=m.get("plan", {}), **{k: arrays[k] for k in cls._ARRAYS},
                   trajectories=arrays.get("trajectories"), first_k=arrays.get("first_k"),
                   first_l=arrays.get("first_l"))


def evaluate(plan: Plan, samples: int = 1000, *, seed: int | np.random.SeedSequence = 0, replay: str = "exact",
             per_step_params: bool = False, confidence: float = 0.95, keep_trajectories: bool = False,
             chunk_blocks: int = 4, jobs: int = 1, scheduler: Any = None, system: SDLCS | None = None,
             terminal_only: bool = False, progress: Callable[[int, int], None] | None = None) -> Evaluation:
    """Monte Carlo evaluation of ``plan`` (see the module docstring).

    Parameters
    ----------
    plan : Plan
    samples : int
        Number of rollouts.
    seed : int or SeedSequence
        The only source of randomness: an integer in [0, 2e9]
        (:data:`sdlcs.model.validate.SEED_MAX`; a negative one is refused) or a SeedSequence.
    replay : {"exact", "eps-consistent"}
    per_step_params : bool
        Draw C, F, h at every step instead of once per trajectory.
    confidence : float
        Level of the Clopper-Pearson interval.
    keep_trajectories : bool
        Keep every sampled trajectory (memory: samples × (N+1) × nx × 8 bytes).
    chunk_blocks : int
        Blocks of :data:`BLOCK` samples handed to a worker at once (does not change results).
    jobs : int
        Local worker processes (does not change results).
    scheduler : str or dask.distributed.Client, optional
        Run the chunks on a Dask cluster instead (does not change results).
    system : SDLCS, optional
        Roll out against another system than the one planned for (model mismatch studies).
    terminal_only : bool
        Count only the terminal inequalities (k = N), the paper's rule for the baselines.
    progress : callable(done, total), optional
        Called after every chunk.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise TaskError(f"samples must be a positive integer, got {samples!r}")
    if not 0 < confidence < 1:
        raise TaskError(f"confidence must be in (0, 1), got {confidence!r}")
    if int(jobs) < 1 or int(chunk_blocks) < 1:
        raise TaskError("jobs and chunk_blocks must be at least 1")
    model = RolloutModel.from_plan(plan, replay, per_step_params, system, terminal_only)
    nblocks = -(-int(samples) // BLOCK)
    blocks = [(b, min(BLOCK, samples - b * BLOCK)) for b in range(nblocks)]
    chunks = [blocks[i:i + chunk_blocks] for i in range(0, nblocks, chunk_blocks)]
    seed_v: Any = seed if isinstance(seed, np.random.SeedSequence) else check_seed(seed)
    t0 = time.perf_counter()
    done = [0]

    def arrived(i: int, res: list[dict[str, Any]]) -> None:
        done[0] += sum(r["n"] for r in res)
        if progress:
            progress(done[0], samples)

    units = [(model, seed_v, ch, keep_trajectories) for ch in chunks]
    per_chunk = run_units(_run_blocks, units, jobs=int(jobs), scheduler=scheduler, on_result=arrived)
    results = [r for res in per_chunk for r in res]
    elapsed = time.perf_counter() - t0
    return _combine(plan, model, results, samples, seed_v, replay, per_step_params, confidence, elapsed,
                    keep_trajectories, terminal_only)


def _combine(plan: Plan, model: RolloutModel, results: Sequence[dict[str, Any]], samples: int, seed: Any,
             replay: str, per_step_params: bool, confidence: float, elapsed: float, keep: bool,
             terminal_only: bool = False) -> Evaluation:
    """Add the per-block partials in block order (so the sums do not depend on chunking)."""
    tot: dict[str, Any] = {}
    for r in results:
        for key in ("violations", "per_ineq", "first_counts", "step_counts", "unsolved", "choices", "choice_samples",
                    "ambiguous", "ambiguous_samples", "sum_x", "sum_xx"):
            tot[key] = r[key] if key not in tot else tot[key] + r[key]
    n = samples
    mean = tot["sum_x"] / n
    cov = (tot["sum_xx"] - n * np.einsum("ki,kj->kij", mean, mean)) / max(n - 1, 1)
    lo, hi = clopper_pearson(tot["violations"], n, confidence)
    seed_int = seed.entropy if isinstance(seed, np.random.SeedSequence) else int(seed)
    return Evaluation(
        samples=n, seed=int(seed_int), replay=replay, per_step_params=per_step_params, confidence=confidence,
        violations=int(tot["violations"]), rate=tot["violations"] / n, ci_low=lo, ci_high=hi, delta=plan.task.delta,
        per_inequality=tot["per_ineq"] / n, first_failure=tot["first_counts"] / n, per_step=tot["step_counts"] / n,
        inequality_names=model.names, terminal_only=terminal_only, lcp_unsolved=int(tot["unsolved"]),
        lcp_choices=int(tot["choices"]), lcp_choice_samples=int(tot["choice_samples"]),
        lcp_ambiguous=int(tot["ambiguous"]), lcp_ambiguous_samples=int(tot["ambiguous_samples"]),
        certificate={"lam_min": min(r["lam_min"] for r in results), "w_min": min(r["w_min"] for r in results),
                     "comp_max": max(r["comp_max"] for r in results)},
        mean=mean, cov=cov, plan_mean=plan.x, plan_cov=plan.Sigma_x, elapsed=elapsed,
        samples_per_second=n / max(elapsed, 1e-12),
        trajectories=np.concatenate([r["x"] for r in results]) if keep else None,
        first_k=np.concatenate([r["first_k"] for r in results]) if keep else None,
        first_l=np.concatenate([r["first_l"] for r in results]) if keep else None,
        plan_summary=plan.summary())
