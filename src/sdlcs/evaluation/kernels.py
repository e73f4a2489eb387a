"""Fused numba kernel of the Monte Carlo rollouts (:mod:`sdlcs.evaluation.montecarlo`).

One call of :func:`rollout_kernel` rolls out a whole block of samples, :data:`LANES` of
them side by side ("lanes"; the inner loops run over the lanes, so that they vectorize).
Per sample it builds the sampled C, F and h and factors the principal blocks of F once
(at every step with ``per_step_params``; only the blocks that contain a sampled entry, the
others are factored once); then, step by step for all lanes, it forms ``q``, solves the
LCPs, advances the states; at the end it checks the state inequalities and adds the
trajectories to the block's partial sums.  Nothing of size (S, N, ...) is allocated
unless the trajectories are asked for.

The LCP
-------
The enumeration is that of :mod:`sdlcs.evaluation.lcp` (its module docstring is the specification),
ported operation by operation so that the results are bit-identical; the pieces that need
no lanes are its own kernels, called from here.  :func:`_factor` is ``_fill_structure``
(block by block; blocks of three or more members are its ``_factor_blocks``),
:func:`_vec_basis` is ``_try_basis`` (with its ``_sign_test``) and ``_certify_kernel`` for
one basis and all lanes, and the choice per lane is ``_enum_one`` (with its ``_better``,
``_c_extend`` and ``_c_spread``) with the certificate of ``_enum_batch``: the same scaled
certificate and tolerances, the same statuses, for a P-matrix the same search order (the
previous step's basis as warm start, then the guess ``{i : q_i < 0}``, then basis-index
order), and for other matrices the full enumeration with duplicate removal,
``n_solutions``, ``ambiguous_Clam`` and the same choice rule (plan's active set by Hamming
distance, then smallest ``sum(λ)``, then lowest basis index).  What only speeds things
up: a basis is evaluated for all lanes when the first lane needs it (a P-matrix lane
usually needs only its warm basis), the certificate is skipped for a basis that no lane
passes the sign test of, the consistency test of singular blocks is only run when no
basis gives a solution (it only decides between FAILED and NO_SOLUTION), and the
certificate of the chosen point is kept from its enumeration instead of being recomputed
(same function, same input).

Samples the kernel does not decide are flagged ``fallback`` and left to the general path
(:func:`sdlcs.evaluation.montecarlo.rollout_block` with ``engine="reference"``): those where the
enumeration ends FAILED on a degenerate problem, which :mod:`sdlcs.evaluation.lcp` then decides by
one LP per basis.  A sample whose q or state becomes non-finite (a diverging rollout) is
unsolved and not rolled on: ``lam = 0`` and NaN states from then on, in both paths.

Arithmetic order: every matrix-vector product is a left-to-right sum over the columns,
``q = ((D x + E u) + h) - shift (+ Lv v)`` and ``x' = (((A x + B u) + C λ) + g) (+ Lw w)``;
the reference path uses the same order, so the two agree bit for bit.  Exact zeros of
A, C, D, Lw, Lv, F and of the inequality rows are skipped, which for finite data can only
change the sign of a zero sum.

Random numbers: :func:`standard_normals` is NumPy's ``Generator(SFC64)`` normal stream,
compiled (see there).

All functions are ``njit(cache=True)`` without ``fastmath`` and without ``parallel``.  The
kernels of :mod:`sdlcs.evaluation.lcp` used here are inlined (``inline="always"``), so they are
compiled with the flags of the function that calls them; numba's cache checks only the
file a function is defined in, so after editing them in ``lcp.py`` touch this file too
(or clear its ``__pycache__``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sdlcs.evaluation.lcp import (_RANK_TOL, _basis_tables, _better, _c_extend, _c_spread, _factor_blocks, _fmax,
                  _sign_test)

__all__ = ["rollout_kernel", "sample_stats", "finish_sums", "factor_all", "basis_tables", "dependent_blocks",
           "RANK_TOL", "standard_normals"]

RANK_TOL = _RANK_TOL
basis_tables = _basis_tables

_SOLVED, _NO_SOLUTION, _FAILED = 0, 1, 2
_OK, _REJECT, _UNCLEAN = 0, 1, 2


def dependent_blocks(nc: int, f_entries: np.ndarray) -> np.ndarray:
    """Bases b >= 1 whose block F_BB contains one of the flat F indices ``f_entries``."""
    out = []
    for b in range(1, 1 << nc):
        for e in f_entries:
            i, j = divmod(int(e), nc)
            if (b >> i) & 1 and (b >> j) & 1:
                out.append(b)
                break
    return np.array(out, dtype=np.int64)


@njit(cache=True, inline="always")
def _gj2_step(piv, p0, p1, px0, px1, o0, o1, ox0, ox1, f):  # pragma: no cover - numba
    """One Gauss-Jordan step of a written-out 2 x 2 block (:func:`_factor`).

    The pivot row ``(p0, p1 | px0, px1)`` of W | X is divided by ``piv``, then, if
    ``f != 0``, ``f`` times it is subtracted from the other row ``(o0, o1 | ox0, ox1)``.
    Returns the new ``p0, p1, px0, px1, o0, o1, ox0, ox1``.
    """
    p0 = p0 / piv
    px0 = px0 / piv
    p1 = p1 / piv
    px1 = px1 / piv
    if f != 0.0:
        o0 -= f * p0
        ox0 -= f * px0
        o1 -= f * p1
        ox1 -= f * px1
    return p0, p1, px0, px1, o0, o1, ox0, ox1


@njit(cache=True, inline="always")
def _factor(F, kk, members, off, rank_tol, todo, inv, regular, nnull, cond, pos, W, X, cperm):  # pragma: no cover
    """``lcp._fill_structure`` for the blocks in ``todo`` (all b >= 1); returns is_p over all blocks.

    ``pos[b]``: block b is nonsingular with a positive determinant.  Blocks of one and two
    members are written out (the same operations); larger ones are ``lcp._factor_blocks``.
    """
    nb = kk.shape[0]
    for t in range(todo.shape[0]):
        b = todo[t]
        k = kk[b]
        if k == 1:  # the same operations as lcp._factor_blocks, written out
            base = off[b]
            i0 = members[b, 0]
            v = F[i0, i0]
            if abs(v) <= rank_tol * abs(v):
                cond[b] = np.inf
                regular[b] = False
                nnull[b] = 1
                pos[b] = False
                inv[base] = 1.0
            else:
                regular[b] = True
                nnull[b] = 0
                pos[b] = not (v < 0.0)
                iv = 1.0 / v
                inv[base] = iv
                cond[b] = abs(v) * abs(iv)
        elif k == 2:  # the same operations as lcp._factor_blocks, written out
            base = off[b]
            m0 = members[b, 0]
            m1 = members[b, 1]
            w00 = F[m0, m0]
            w01 = F[m0, m1]
            w10 = F[m1, m0]
            w11 = F[m1, m1]
            x00 = 1.0
            x01 = 0.0
            x10 = 0.0
            x11 = 1.0
            amax = 0.0
            if abs(w00) > amax:
                amax = abs(w00)
            if abs(w01) > amax:
                amax = abs(w01)
            if abs(w10) > amax:
                amax = abs(w10)
            if abs(w11) > amax:
                amax = abs(w11)
            cp0 = 0
            cp1 = 1
            thr = rank_tol * amax
            sgn = 1.0
            r = 2
            best = -1.0
            p = 0
            pc = 0
            if abs(w00) > best:
                best = abs(w00)
            if abs(w01) > best:
                best = abs(w01)
                pc = 1
            if abs(w10) > best:
                best = abs(w10)
                p = 1
                pc = 0
            if abs(w11) > best:
                best = abs(w11)
                p = 1
                pc = 1
            if best <= thr:
                r = 0
            else:
                if p != 0:
                    w00, w10 = w10, w00
                    w01, w11 = w11, w01
                    x00, x10 = x10, x00
                    x01, x11 = x11, x01
                    sgn = -sgn
                if pc != 0:
                    w00, w01 = w01, w00
                    w10, w11 = w11, w10
                    cp0, cp1 = cp1, cp0
                    sgn = -sgn
                if w00 < 0.0:
                    sgn = -sgn
                w00, w01, x00, x01, w10, w11, x10, x11 = _gj2_step(w00, w00, w01, x00, x01, w10, w11, x10, x11, w10)
                best = -1.0
                if abs(w11) > best:
                    best = abs(w11)
                if best <= thr:
                    r = 1
                else:
                    if w11 < 0.0:
                        sgn = -sgn
                    w10, w11, x10, x11, w00, w01, x00, x01 = _gj2_step(w11, w10, w11, x10, x11, w00, w01, x00, x01,
                                                                       w01)
            if r == 2:
                regular[b] = True
                nnull[b] = 0
                pos[b] = sgn > 0.0
                inv[base + cp0 * 2] = x00
                inv[base + cp0 * 2 + 1] = x01
                inv[base + cp1 * 2] = x10
                inv[base + cp1 * 2 + 1] = x11
                na = 0.0
                ni = 0.0
                na = max(na, (0.0 + abs(F[m0, m0])) + abs(F[m0, m1]))
                ni = max(ni, (0.0 + abs(inv[base])) + abs(inv[base + 1]))
                na = max(na, (0.0 + abs(F[m1, m0])) + abs(F[m1, m1]))
                ni = max(ni, (0.0 + abs(inv[base + 2])) + abs(inv[base + 3]))
                cond[b] = na * ni
            else:
                cond[b] = np.inf
                regular[b] = False
                nnull[b] = 2 - r
                pos[b] = False
                if r == 0:
                    inv[base] = 1.0
                    inv[base + 1] = 0.0
                    inv[base + 2] = 0.0
                    inv[base + 3] = 1.0
                else:
                    m = 0.0
                    if abs(x10) > m:
                        m = abs(x10)
                    if abs(x11) > m:
                        m = abs(x11)
                    if m == 0.0:
                        m = 1.0
                    inv[base] = x10 / m
                    inv[base + 1] = x11 / m
        else:
            pos[b] = _factor_blocks(F, kk, members, off, rank_tol, b, b + 1, inv, regular, nnull, cond, W, X, cperm)
    is_p = True
    for b in range(1, nb):
        if not pos[b]:
            is_p = False
    return is_p


@njit(cache=True, error_model="numpy")  # a marked lane may divide by zero: no exception
def _factor_lanes(FS, nv, kk, members, off, rank_tol, todo, invS, condS, regS, nnullS, posS, ispS, fmaxS,
                  WL, XL, lw, li, cpl, Fs1, inv1, reg1, nnull1, cond1, pos1, W, X, cperm, todo1):  # pragma: no cover
    """:func:`_factor` of the blocks in ``todo`` for lanes 0..nv-1 side by side; then is_p and max|F| per lane.

    ``FS[i * nc + j, v]`` is lane v's F.  A block is eliminated for all lanes with the pivots
    that the first lane's complete pivoting picks; a lane whose own search picks another
    pivot (or another rank) is marked and factored again on its own by :func:`_factor`,
    so every lane gets exactly the operations of ``lcp._fill_structure``.  Scratch:
    ``WL``, ``XL`` (nc*nc, V), ``lw`` (8, V), ``li`` (2, V), ``cpl`` (nc,), and the one-lane
    buffers of :func:`_factor`.
    """
    nc = Fs1.shape[0]
    nb = kk.shape[0]
    amax = lw[0]
    sgn = lw[1]
    best = lw[2]
    piv = lw[3]
    thr = lw[4]
    fv = lw[5]
    na = lw[6]
    ni = lw[7]
    pidx = li[0]
    bad = li[1]
    for t in range(todo.shape[0]):
        b = todo[t]
        k = kk[b]
        base = off[b]
        for a in range(k):
            cpl[a] = a
            ia = members[b, a]
            for c in range(k):
                src = ia * nc + members[b, c]
                e = a * k + c
                one = 1.0 if a == c else 0.0
                for v in range(nv):
                    WL[e, v] = FS[src, v]
                    XL[e, v] = one
        for v in range(nv):
            amax[v] = 0.0
            sgn[v] = 1.0
            bad[v] = 0
        for e in range(k * k):
            for v in range(nv):
                x = abs(WL[e, v])
                amax[v] = x if x > amax[v] else amax[v]
        for v in range(nv):
            thr[v] = rank_tol * amax[v]
        r = k
        for j in range(k):
            for v in range(nv):
                best[v] = -1.0
                pidx[v] = j * k + j
            for i in range(j, k):
                for c in range(j, k):
                    e = i * k + c
                    for v in range(nv):
                        x = abs(WL[e, v])
                        gt = x > best[v]
                        best[v] = x if gt else best[v]
                        pidx[v] = e if gt else pidx[v]
            ref = -1
            for v in range(nv):
                if bad[v] == 0:
                    ref = v
                    break
            if ref < 0:
                break  # every lane is done again on its own
            if best[ref] <= thr[ref]:  # rank j
                for v in range(nv):
                    bad[v] = bad[v] if best[v] <= thr[v] else 1
                r = j
                break
            pe = pidx[ref]
            for v in range(nv):
                bad[v] = 1 if (best[v] <= thr[v] or pidx[v] != pe) else bad[v]
            p = pe // k
            pc = pe - p * k
            if p != j:
                for c in range(k):
                    e1 = p * k + c
                    e2 = j * k + c
                    for v in range(nv):
                        tw = WL[e1, v]
                        WL[e1, v] = WL[e2, v]
                        WL[e2, v] = tw
                        tx = XL[e1, v]
                        XL[e1, v] = XL[e2, v]
                        XL[e2, v] = tx
                for v in range(nv):
                    sgn[v] = -sgn[v]
            if pc != j:
                for i in range(k):
                    e1 = i * k + pc
                    e2 = i * k + j
                    for v in range(nv):
                        tw = WL[e1, v]
                        WL[e1, v] = WL[e2, v]
                        WL[e2, v] = tw
                ti = cpl[pc]
                cpl[pc] = cpl[j]
                cpl[j] = ti
                for v in range(nv):
                    sgn[v] = -sgn[v]
            ej = j * k + j
            for v in range(nv):
                pv = WL[ej, v]
                piv[v] = pv
                sgn[v] = -sgn[v] if pv < 0.0 else sgn[v]
            for c in range(k):
                e = j * k + c
                for v in range(nv):
                    WL[e, v] = WL[e, v] / piv[v]
                    XL[e, v] = XL[e, v] / piv[v]
            for i in range(k):
                if i != j:
                    ei = i * k + j
                    for v in range(nv):
                        fv[v] = WL[ei, v]
                    for c in range(k):
                        e = i * k + c
                        ejc = j * k + c
                        for v in range(nv):
                            f = fv[v]
                            nz = f != 0.0
                            WL[e, v] = WL[e, v] - f * WL[ejc, v] if nz else WL[e, v]
                            XL[e, v] = XL[e, v] - f * XL[ejc, v] if nz else XL[e, v]
        if r == k:
            for j in range(k):
                row = cpl[j]
                for c in range(k):
                    e = j * k + c
                    d = base + row * k + c
                    for v in range(nv):
                        invS[d, v] = XL[e, v]
            for v in range(nv):
                regS[b, v] = True
                nnullS[b, v] = 0
                posS[b, v] = sgn[v] > 0.0
                na[v] = 0.0
                ni[v] = 0.0
            for a in range(k):
                for v in range(nv):
                    amax[v] = 0.0  # row sums of |F_BB|
                    best[v] = 0.0  # ... and of |inv|
                ia = members[b, a]
                for c in range(k):
                    src = ia * nc + members[b, c]
                    d = base + a * k + c
                    for v in range(nv):
                        amax[v] += abs(FS[src, v])
                        best[v] += abs(invS[d, v])
                for v in range(nv):
                    na[v] = max(na[v], amax[v])
                    ni[v] = max(ni[v], best[v])
            for v in range(nv):
                condS[b, v] = na[v] * ni[v]
        else:
            for v in range(nv):
                condS[b, v] = np.inf
                regS[b, v] = False
                nnullS[b, v] = k - r
                posS[b, v] = False
            for t2 in range(k - r):
                for v in range(nv):
                    amax[v] = 0.0
                for c in range(k):
                    e = (r + t2) * k + c
                    for v in range(nv):
                        x = abs(XL[e, v])
                        amax[v] = x if x > amax[v] else amax[v]
                for v in range(nv):
                    amax[v] = 1.0 if amax[v] == 0.0 else amax[v]
                for c in range(k):
                    e = (r + t2) * k + c
                    d = base + t2 * k + c
                    for v in range(nv):
                        invS[d, v] = XL[e, v] / amax[v]
        for v in range(nv):  # the lanes that took another path: on their own
            if bad[v]:
                for i in range(nc):
                    for j in range(nc):
                        Fs1[i, j] = FS[i * nc + j, v]
                todo1[0] = b
                _factor(Fs1, kk, members, off, rank_tol, todo1, inv1, reg1, nnull1, cond1, pos1, W, X, cperm)
                for e in range(k * k):
                    invS[base + e, v] = inv1[base + e]
                condS[b, v] = cond1[b]
                regS[b, v] = reg1[b]
                nnullS[b, v] = nnull1[b]
                posS[b, v] = pos1[b]
    for v in range(nv):
        isp = True
        for b in range(1, nb):
            isp = isp & posS[b, v]
        ispS[v] = isp
        fm = 0.0
        for e in range(nc * nc):
            x = abs(FS[e, v])
            if x > fm:
                fm = x
        fmaxS[v] = fm


@njit(cache=True)
def factor_all(F, kk, members, off, rank_tol, inv, regular, nnull, cond, pos):  # pragma: no cover - numba
    """All blocks of F (what ``lcp._fill_structure`` does); returns is_p."""
    n = F.shape[0]
    nb = kk.shape[0]
    regular[0] = True
    nnull[0] = 0
    cond[0] = 1.0
    pos[0] = True
    todo = np.arange(1, nb)
    W = np.empty((n, n))
    X = np.empty((n, n))
    cperm = np.empty(n, np.int64)
    return _factor(F, kk, members, off, rank_tol, todo, inv, regular, nnull, cond, pos, W, X, cperm)


@njit(cache=True, inline="always")
def _set_params(F0, h0, C0, Fs, hs, Cs, tgt, idx, std, did, xi, s, p):  # pragma: no cover - numba
    """Fs, hs, Cs = nominal + xi[draw] * std on the uncertain entries (as ``RolloutModel.params``)."""
    nc = F0.shape[0]
    for e in range(tgt.shape[0]):
        v = xi[s, p, did[e]] * std[e]
        j = idx[e]
        t = tgt[e]
        if t == 1:
            Fs[j // nc, j % nc] = F0[j // nc, j % nc] + v
        elif t == 2:
            hs[j] = h0[j] + v
        else:
            Cs[j // nc, j % nc] = C0[j // nc, j % nc] + v


@njit(cache=True, inline="always")
def sample_stats(xs, ia, ithr, istart, ilist, ip, ij, per_ineq, sum_x, sum_xx):  # pragma: no cover - numba
    """Check one trajectory xs (N+1, nx) and add it to the partial sums.

    ``sum_xx`` gets only its lower triangle (``j <= i``); :func:`finish_sums` mirrors it.
    ``ip``, ``ij``: CSR pattern of the inequality rows ``ia``.  Returns the first failure
    (step, inequality), (-1, -1) if none: the earliest step, then the first inequality in
    task order at that step.
    """
    nx = xs.shape[1]
    fk = -1
    fl = -1
    for k in range(xs.shape[0]):
        for t in range(istart[k], istart[k + 1]):
            l = ilist[t]
            val = 0.0
            for t2 in range(ip[l], ip[l + 1]):
                j = ij[t2]
                val += ia[l, j] * xs[k, j]
            if val > ithr[l]:
                per_ineq[l] += 1
                if fk < 0:
                    fk = k
                    fl = l
        for i in range(nx):
            xv = xs[k, i]
            sum_x[k, i] += xv
            for j in range(i + 1):
                sum_xx[k, i, j] += xv * xs[k, j]
    return fk, fl


@njit(cache=True)
def finish_sums(sum_xx):  # pragma: no cover - numba
    """Mirror the lower triangle of every sum_xx[k] into the upper one."""
    nx = sum_xx.shape[1]
    for k in range(sum_xx.shape[0]):
        for i in range(nx):
            for j in range(i):
                sum_xx[k, j, i] = sum_xx[k, i, j]


@njit(cache=True)
def _vec_basis(b, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS, pat_p, pat_j, tol,
               lamB, codeB, lminB, wminB, compB, slamB, wk, fin):  # pragma: no cover - numba
    """``lcp._try_basis`` (and its certificate) of basis b for lanes 0..nv-1, operation by operation.

    Fills ``lamB[b]`` (clipped; meaningful where the code is _OK), ``codeB[b]`` and, where
    some lane passed the sign test, ``lminB``/``wminB``/``compB``/``slamB``.  ``wk`` is
    scratch (9 + nc, V), ``fin`` scratch (V,).  Returns the number of lanes that passed the sign
    test (0: nothing was certified, every code is _REJECT or _UNCLEAN).  Blocks of up to
    three members have their loops fused (the same operations, in the same order).
    """
    nc = qS.shape[0]
    inf = np.inf
    lt = wk[9:9 + nc]  # this basis' lam for all lanes (stays in the L1 cache); lamB[b] gets it if needed
    acc = wk[0]
    vmn = wk[1]
    vmx = wk[2]
    marg = wk[3]
    lmn = wk[4]
    lmx = wk[5]
    s_w = wk[6]
    wmn = wk[7]
    cmp_ = wk[8]
    kb = kk[b]
    base = off[b]
    for i in range(nc):
        if not (b >> i) & 1:
            for v in range(nv):
                lt[i, v] = 0.0
    nok = 0
    if kb == 0:
        for v in range(nv):
            codeB[b, v] = _OK
            marg[v] = max(tol, 2.3e-13 * condS[b, v])
        nok = nv
    elif kb == 1:  # the general loops below, fused (same operations)
        m0 = members[b, 0]
        for v in range(nv):
            acc0 = 0.0
            acc0 += invS[base, v] * qS[m0, v]
            val0 = -acc0
            lt[m0, v] = val0
            mn = val0 if val0 < 0.0 else 0.0
            a0 = abs(val0)
            mx = a0 if a0 > 0.0 else 0.0
            cd, mg = _sign_test(mn, mx, condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    elif kb == 2:
        m0 = members[b, 0]
        m1_ = members[b, 1]
        for v in range(nv):
            q0 = qS[m0, v]
            q1 = qS[m1_, v]
            acc0 = 0.0
            acc0 += invS[base, v] * q0
            acc0 += invS[base + 1, v] * q1
            acc1 = 0.0
            acc1 += invS[base + 2, v] * q0
            acc1 += invS[base + 3, v] * q1
            val0 = -acc0
            val1 = -acc1
            lt[m0, v] = val0
            lt[m1_, v] = val1
            mn = val0 if val0 < 0.0 else 0.0
            mn = val1 if val1 < mn else mn
            a0 = abs(val0)
            mx = a0 if a0 > 0.0 else 0.0
            a1 = abs(val1)
            mx = a1 if a1 > mx else mx
            cd, mg = _sign_test(mn, mx, condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    elif kb == 3:
        m0 = members[b, 0]
        m1_ = members[b, 1]
        m2 = members[b, 2]
        for v in range(nv):
            q0 = qS[m0, v]
            q1 = qS[m1_, v]
            q2 = qS[m2, v]
            acc0 = 0.0
            acc0 += invS[base, v] * q0
            acc0 += invS[base + 1, v] * q1
            acc0 += invS[base + 2, v] * q2
            acc1 = 0.0
            acc1 += invS[base + 3, v] * q0
            acc1 += invS[base + 4, v] * q1
            acc1 += invS[base + 5, v] * q2
            acc2 = 0.0
            acc2 += invS[base + 6, v] * q0
            acc2 += invS[base + 7, v] * q1
            acc2 += invS[base + 8, v] * q2
            val0 = -acc0
            val1 = -acc1
            val2 = -acc2
            lt[m0, v] = val0
            lt[m1_, v] = val1
            lt[m2, v] = val2
            mn = val0 if val0 < 0.0 else 0.0
            mn = val1 if val1 < mn else mn
            mn = val2 if val2 < mn else mn
            a0 = abs(val0)
            mx = a0 if a0 > 0.0 else 0.0
            a1 = abs(val1)
            mx = a1 if a1 > mx else mx
            a2 = abs(val2)
            mx = a2 if a2 > mx else mx
            cd, mg = _sign_test(mn, mx, condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    else:
        for v in range(nv):
            vmn[v] = 0.0
            vmx[v] = 0.0
        for a in range(kb):
            for v in range(nv):
                acc[v] = 0.0
            rb = base + a * kb
            for c in range(kb):
                col = members[b, c]
                for v in range(nv):
                    acc[v] += invS[rb + c, v] * qS[col, v]
            im = members[b, a]
            for v in range(nv):
                val = -acc[v]
                lt[im, v] = val
                vmn[v] = val if val < vmn[v] else vmn[v]
                av = abs(val)
                vmx[v] = av if av > vmx[v] else vmx[v]
        for v in range(nv):
            cd, mg = _sign_test(vmn[v], vmx[v], condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    if nok == 0:
        return 0  # no lane passes the sign test: nothing to certify (lamB[b] is not needed)
    for a in range(kb):
        im = members[b, a]
        for v in range(nv):
            tv = lt[im, v]
            lt[im, v] = 0.0 if tv <= 0.0 else tv
    # lcp._certify_kernel
    for v in range(nv):
        lmn[v] = inf
        lmx[v] = 0.0
    for i in range(nc):
        for v in range(nv):
            tv = lt[i, v]
            lmn[v] = tv if tv < lmn[v] else lmn[v]
            at = abs(tv)
            lmx[v] = at if at > lmx[v] else lmx[v]
    for v in range(nv):
        slamB[b, v] = max(1.0, lmx[v])
        s_w[v] = max(sqS[v], fmaxS[v] * lmx[v])
        wmn[v] = inf
        cmp_[v] = 0.0
        fin[v] = True
    for i in range(nc):
        for v in range(nv):
            acc[v] = qS[i, v]
        for t in range(pat_p[6, i], pat_p[6, i + 1]):
            j = pat_j[t]
            for v in range(nv):
                acc[v] += FS[i * nc + j, v] * lt[j, v]
        for v in range(nv):
            sv = acc[v]
            lv = lt[i, v]
            wmn[v] = sv if sv < wmn[v] else wmn[v]
            cv = abs(lv * sv)
            cmp_[v] = cv if cv > cmp_[v] else cmp_[v]
            fin[v] = fin[v] & np.isfinite(sv) & np.isfinite(lv)
    for v in range(nv):
        sl = slamB[b, v]
        cd = codeB[b, v]
        if cd == _OK:
            if not fin[v] or not (lmn[v] >= -tol * sl and wmn[v] >= -tol * s_w[v]):
                cd = _REJECT
            elif not (cmp_[v] <= tol * sl * s_w[v]):
                cd = _UNCLEAN
            if cd == _REJECT and wmn[v] >= -marg[v] * s_w[v]:
                cd = _UNCLEAN
        codeB[b, v] = cd
        lminB[b, v] = lmn[v]
        wminB[b, v] = wmn[v]
        compB[b, v] = cmp_[v]
    for i in range(nc):
        for v in range(nv):
            lamB[b, i, v] = lt[i, v]
    return nok



#: Samples rolled out side by side (the lanes of the vector loops).  Fixed: the partial
#: sums of a block are added lane by lane, so this is part of the numbers of a seed.
LANES = 128
#: Width of the lane-wise partial sums (combined in a fixed order at the end of a block).
_PW = 4


@njit(cache=True)
def rollout_kernel(A, Bu, C0, g, D, Eu, F0, h0, x0, shift, prefer, Lw, Lv,
                   tgt, idx, std, did, per_step, f_rand, c_rand, dep, crows, xi, wn, vn,
                   kk, members, off, tol, rank_tol,
                   ia, ithr, istart, ilist, pat_p, pat_j,
                   store_x, x_out, store_lam, lam_out,
                   unsolved, choices, ambiguous, lam_min, w_min, comp_max, fallback,
                   per_ineq, first_k, first_l, bad, sum_x, sum_xx):  # pragma: no cover - numba
    """Roll out ``S = wn.shape[1]`` samples, :data:`LANES` at a time; see the module docstring.

    ``xi`` is (S, P, n_draws) with P = N (per-step parameters) or 1; ``wn`` (N, S, rw),
    ``vn`` (N, S, rv).  ``dep`` lists the blocks that contain a sampled F entry and
    ``crows`` the non-zero rows of C (the others add exactly nothing to the Cλ range test).
    ``pat_p[m]``, ``pat_j`` are the CSR patterns (row pointers, columns) of the matrices
    m = 0 A, 1 D, 2 C (with its sampled entries), 3 Lw, 4 Lv, 5 the inequality rows,
    6 F (with its sampled entries): the products skip exact zeros, which changes nothing
    but the sign of a zero sum for finite data (and a diverged sample is not rolled on).
    ``ilist[istart[k]:istart[k+1]]`` are the inequalities at step k in task order, ``ia``
    their rows and ``ithr`` their thresholds.  Per-sample outputs are written for every
    sample; the partial sums (``per_ineq``, ``sum_x``, ``sum_xx`` lower triangle) and
    ``first_k``/``first_l``/``bad`` only for samples that are not ``fallback``.

    Every sample is computed with exactly the scalar operations of :mod:`sdlcs.evaluation.lcp`; the
    lanes only change the order in which samples are visited (and of the partial sums).
    """
    V = LANES
    S = wn.shape[1]
    N = shift.shape[0]
    nx = A.shape[0]
    nc = F0.shape[0]
    rw = Lw.shape[1]
    rv = Lv.shape[1]
    nb = kk.shape[0]
    ninv = off[nb]
    has_c = not c_rand
    inf = np.inf
    # ---- scalar structure scratch (one sample at a time)
    inv1 = np.empty(ninv)
    reg1 = np.empty(nb, np.bool_)
    nnull1 = np.empty(nb, np.int64)
    cond1 = np.empty(nb)
    pos1 = np.empty(nb, np.bool_)
    W = np.empty((nc, nc))
    X = np.empty((nc, nc))
    cperm = np.empty(nc, np.int64)
    Fs1 = F0.copy()
    hs1 = h0.copy()
    Cs1 = C0.copy()
    isp1 = factor_all(Fs1, kk, members, off, rank_tol, inv1, reg1, nnull1, cond1, pos1)
    fmax1 = _fmax(Fs1)
    # ---- per-lane data
    invS = np.empty((ninv, V))
    condS = np.empty((nb, V))
    regS = np.empty((nb, V), np.bool_)
    nnullS = np.empty((nb, V), np.int64)
    posS = np.empty((nb, V), np.bool_)
    WL = np.empty((nc * nc, V))
    XL = np.empty((nc * nc, V))
    lw = np.empty((8, V))
    li = np.empty((2, V), np.int64)
    cpl = np.empty(nc, np.int64)
    todo1 = np.empty(1, np.int64)
    ispS = np.empty(V, np.bool_)
    fmaxS = np.empty(V)
    FS = np.empty((nc * nc, V))
    hS = np.empty((nc, V))
    CS = np.empty((nx * nc, V))
    for v in range(V):
        for p in range(ninv):
            invS[p, v] = inv1[p]
        for b in range(nb):
            condS[b, v] = cond1[b]
            regS[b, v] = reg1[b]
            nnullS[b, v] = nnull1[b]
            posS[b, v] = pos1[b]
        ispS[v] = isp1
        fmaxS[v] = fmax1
        for i in range(nc):
            hS[i, v] = h0[i]
            for j in range(nc):
                FS[i * nc + j, v] = F0[i, j]
        for i in range(nx):
            for j in range(nc):
                CS[i * nc + j, v] = C0[i, j]
    qS = np.empty((nc, V))
    sqS = np.empty(V)
    finq = np.empty(V, np.bool_)
    lamS = np.zeros((nc, V))
    traj = np.zeros((N + 1, nx, V))
    warm = np.empty(V, np.int64)
    dead = np.empty(V, np.bool_)
    fbv = np.empty(V, np.bool_)
    uns = np.empty(V, np.bool_)
    nch = np.empty(V, np.int64)
    namb = np.empty(V, np.int64)
    lmin_s = np.empty(V)
    wmin_s = np.empty(V)
    comp_s = np.empty(V)
    fk = np.empty(V, np.int64)
    fl = np.empty(V, np.int64)
    # ---- per-basis work (all lanes)
    lamB = np.empty((nb, nc, V))
    codeB = np.empty((nb, V), np.int64)
    lminB = np.empty((nb, V))
    wminB = np.empty((nb, V))
    compB = np.empty((nb, V))
    slamB = np.empty((nb, V))
    done = np.zeros(nb, np.bool_)
    hand = np.zeros(V, np.bool_)
    nokB = np.zeros(nb, np.int64)
    actb = np.zeros(nb, np.int64)
    wk = np.empty((9 + nc, V))
    fin = np.empty(V, np.bool_)
    xa = np.empty(V)
    xc = np.empty(V)
    xw = np.empty(V)
    # ---- non-P candidates (one lane at a time)
    cslam = np.empty(nb)
    csum = np.empty(nb)
    cact = np.empty(nb, np.int64)
    cbas = np.empty(nb, np.int64)
    clo = np.empty(max(crows.shape[0], 1))
    chi = np.empty(max(crows.shape[0], 1))
    # ---- lane-wise partial sums
    psx = np.zeros((N + 1, nx, _PW))
    psxx = np.zeros((N + 1, nx, nx, _PW))
    for c0 in range(0, S, V):
        nv = min(V, S - c0)
        # ---- per-sample state
        for v in range(nv):
            for i in range(nx):
                traj[0, i, v] = x0[i]
            warm[v] = -1
            dead[v] = False
            fbv[v] = False
            uns[v] = False
            nch[v] = 0
            namb[v] = 0
            lmin_s[v] = inf
            wmin_s[v] = inf
            comp_s[v] = 0.0
        for k in range(N):
            if per_step or k == 0:  # this step's (per_step_params) or the samples' parameters
                for v in range(nv):
                    _set_params(F0, h0, C0, Fs1, hs1, Cs1, tgt, idx, std, did, xi, c0 + v, k if per_step else 0)
                    for i in range(nc):
                        hS[i, v] = hs1[i]
                        for j in range(nc):
                            FS[i * nc + j, v] = Fs1[i, j]
                    if c_rand:
                        for i in range(nx):
                            for j in range(nc):
                                CS[i * nc + j, v] = Cs1[i, j]
                if f_rand:
                    _factor_lanes(FS, nv, kk, members, off, rank_tol, dep, invS, condS, regS, nnullS, posS, ispS,
                                  fmaxS, WL, XL, lw, li, cpl, Fs1, inv1, reg1, nnull1, cond1, pos1, W, X, cperm,
                                  todo1)
            # ---- q = ((D x + E u) + h) - shift (+ Lv v)
            for v in range(nv):
                sqS[v] = 1.0
                finq[v] = True
            for i in range(nc):
                for v in range(nv):
                    xa[v] = 0.0
                for t in range(pat_p[1, i], pat_p[1, i + 1]):
                    j = pat_j[t]
                    cf = D[i, j]
                    for v in range(nv):
                        xa[v] += cf * traj[k, j, v]
                eu = Eu[k, i]
                sh = shift[k, i]
                for v in range(nv):
                    xa[v] = ((xa[v] + eu) + hS[i, v]) - sh
                if rv:
                    for v in range(nv):
                        xw[v] = 0.0
                    for t in range(pat_p[4, i], pat_p[4, i + 1]):
                        j = pat_j[t]
                        cf = Lv[i, j]
                        for v in range(nv):
                            xw[v] += cf * vn[k, c0 + v, j]
                    for v in range(nv):
                        xa[v] = xa[v] + xw[v]
                for v in range(nv):
                    a = xa[v]
                    qS[i, v] = a
                    finq[v] = finq[v] & np.isfinite(a)
                    aa = abs(a)
                    sqS[v] = aa if aa > sqS[v] else sqS[v]
            # ---- the bases are tried for all lanes at once, when a lane first needs them
            for b in range(nb):
                done[b] = False
            nact = -1  # bases some lane passed the sign test of (for the other matrices), not yet listed
            # ---- P-matrix lanes whose warm basis (the first lane's) certifies: all at once
            wu = -1
            for v in range(nv):
                if not (dead[v] or fbv[v]) and finq[v] and ispS[v]:
                    wu = warm[v]
                    break
            if wu >= 0 and wu < nb:
                if not done[wu]:
                    nokB[wu] = _vec_basis(wu, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                          pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB, wk, fin)
                    done[wu] = True
                for v in range(nv):
                    hv = ((not dead[v]) & (not fbv[v]) & finq[v] & ispS[v] & (warm[v] == wu)
                          & (codeB[wu, v] == _OK))
                    hand[v] = hv
                    lm = lminB[wu, v]
                    lmin_s[v] = lm if (hv & (lm < lmin_s[v])) else lmin_s[v]
                    wm = wminB[wu, v]
                    wmin_s[v] = wm if (hv & (wm < wmin_s[v])) else wmin_s[v]
                    cm = compB[wu, v]
                    comp_s[v] = cm if (hv & (cm > comp_s[v])) else comp_s[v]
                for i in range(nc):
                    for v in range(nv):
                        lamS[i, v] = lamB[wu, i, v] if hand[v] else lamS[i, v]
            else:
                for v in range(nv):
                    hand[v] = False
            # ---- the choice per lane (lcp._enum_one)
            pref = prefer[k]
            for v in range(nv):
                if hand[v]:
                    continue  # solved above: warm basis kept, one solution
                if dead[v] or fbv[v]:
                    for i in range(nc):
                        lamS[i, v] = 0.0
                    continue
                if not finq[v]:
                    uns[v] = True
                    warm[v] = -1
                    for i in range(nc):
                        lamS[i, v] = 0.0
                    continue
                sel = -1
                ns = 1
                am = False
                if ispS[v]:
                    w0 = warm[v]
                    guess = 0
                    for i in range(nc):
                        if qS[i, v] < 0.0:
                            guess |= 1 << i
                    if w0 >= 0 and w0 < nb:
                        if not done[w0]:
                            nokB[w0] = _vec_basis(w0, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                   pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB, wk, fin)
                            done[w0] = True
                        if codeB[w0, v] == _OK:
                            sel = w0
                    if sel < 0 and guess != w0:
                        if not done[guess]:
                            nokB[guess] = _vec_basis(guess, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                   pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB, wk, fin)
                            done[guess] = True
                        if codeB[guess, v] == _OK:
                            sel = guess
                    if sel < 0:
                        for b in range(nb):
                            if b == w0 or b == guess:
                                continue
                            if not done[b]:
                                nokB[b] = _vec_basis(b, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                       pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB,
                                                       wk, fin)
                                done[b] = True
                            if codeB[b, v] == _OK:
                                sel = b
                                break
                    if sel < 0:
                        fbv[v] = True  # lcp.py decides this one by an LP: the general path
                        for i in range(nc):
                            lamS[i, v] = 0.0
                        continue
                else:
                    ncand = 0
                    best = -1
                    cscale = 0.0
                    undecided = False
                    if nact < 0:  # every basis, for all lanes; then only those some lane passed
                        nact = 0
                        for b in range(nb):
                            if not done[b]:
                                nokB[b] = _vec_basis(b, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                       pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB,
                                                       wk, fin)
                                done[b] = True
                            if nokB[b] > 0:
                                actb[nact] = b
                                nact += 1
                    for tb in range(nact):  # in basis-index order, as lcp._enum_one
                        b = actb[tb]
                        if not regS[b, v]:
                            continue  # consistency only matters without any solution (below)
                        if codeB[b, v] != _OK:
                            continue  # _UNCLEAN only matters without any solution (below)
                        sl = slamB[b, v]
                        dup = False
                        for jc in range(ncand):
                            bo = cbas[jc]
                            d = 0.0
                            for i in range(nc):
                                e = abs(lamB[b, i, v] - lamB[bo, i, v])
                                if e > d:
                                    d = e
                            if d <= tol * max(sl, cslam[jc]):
                                dup = True
                                break
                        if dup:
                            continue
                        tot = 0.0
                        act = 0
                        for i in range(nc):
                            lv = lamB[b, i, v]
                            tot += lv
                            if lv > tol * sl:
                                act |= 1 << i
                        cslam[ncand] = sl
                        csum[ncand] = tot
                        cact[ncand] = act
                        cbas[ncand] = b
                        if has_c:
                            for t in range(crows.shape[0]):
                                r = crows[t]
                                sc = 0.0
                                sa = 0.0
                                for i in range(nc):
                                    sc += C0[r, i] * lamB[b, i, v]
                                    sa += abs(C0[r, i]) * lamB[b, i, v]
                                lo, hi, cscale = _c_extend(sc, sa, ncand == 0, clo[t], chi[t], cscale)
                                clo[t] = lo
                                chi[t] = hi
                        if best < 0 or _better(act, tot, pref, cact[best], csum[best], tol):
                            best = ncand
                            sel = b
                        ncand += 1
                    if ncand == 0:
                        for b in range(nb):
                            if regS[b, v] and codeB[b, v] == _UNCLEAN:
                                undecided = True
                                break
                        if not undecided:
                            ctol = tol * sqS[v]
                            for b in range(nb):
                                if regS[b, v]:
                                    continue
                                kb = kk[b]
                                base = off[b]
                                cons = True
                                for t in range(nnullS[b, v]):
                                    sc = 0.0
                                    for c in range(kb):
                                        sc += invS[base + t * kb + c, v] * qS[members[b, c], v]
                                    if abs(sc) > ctol:
                                        cons = False
                                        break
                                if cons:
                                    undecided = True
                                    break
                        for i in range(nc):
                            lamS[i, v] = 0.0
                        if undecided:
                            fbv[v] = True  # FAILED on a degenerate problem: lcp.py decides it by an LP
                        else:
                            uns[v] = True  # NO_SOLUTION
                            warm[v] = -1
                        continue
                    ns = ncand
                    if has_c:
                        am = _c_spread(clo, chi, crows.shape[0], cscale, tol)
                    else:
                        am = ncand > 1
                # SOLVED with basis sel
                warm[v] = sel
                for i in range(nc):
                    lamS[i, v] = lamB[sel, i, v]
                if ns > 1:
                    nch[v] += 1
                if am:
                    namb[v] += 1
                if lminB[sel, v] < lmin_s[v]:
                    lmin_s[v] = lminB[sel, v]
                if wminB[sel, v] < wmin_s[v]:
                    wmin_s[v] = wminB[sel, v]
                if compB[sel, v] > comp_s[v]:
                    comp_s[v] = compB[sel, v]
            if store_lam:
                for v in range(nv):
                    for i in range(nc):
                        lam_out[c0 + v, k, i] = lamS[i, v]
            # ---- x' = (((A x + B u) + C lam) + g) (+ Lw w), into traj[k + 1]
            for v in range(nv):
                fin[v] = finq[v] & (not dead[v])
            for i in range(nx):
                for v in range(nv):
                    xa[v] = 0.0
                    xc[v] = 0.0
                for t in range(pat_p[0, i], pat_p[0, i + 1]):
                    j = pat_j[t]
                    cf = A[i, j]
                    for v in range(nv):
                        xa[v] += cf * traj[k, j, v]
                for t in range(pat_p[2, i], pat_p[2, i + 1]):
                    j = pat_j[t]
                    if c_rand:
                        for v in range(nv):
                            xc[v] += CS[i * nc + j, v] * lamS[j, v]
                    else:
                        cf = C0[i, j]
                        for v in range(nv):
                            xc[v] += cf * lamS[j, v]
                bu = Bu[k, i]
                gi = g[i]
                for v in range(nv):
                    xa[v] = ((xa[v] + bu) + xc[v]) + gi
                if rw:
                    for v in range(nv):
                        xw[v] = 0.0
                    for t in range(pat_p[3, i], pat_p[3, i + 1]):
                        j = pat_j[t]
                        cf = Lw[i, j]
                        for v in range(nv):
                            xw[v] += cf * wn[k, c0 + v, j]
                    for v in range(nv):
                        xa[v] = xa[v] + xw[v]
                for v in range(nv):
                    a = xa[v]
                    traj[k + 1, i, v] = a
                    fin[v] = fin[v] & np.isfinite(a)
            # a diverged lane is unsolved and not rolled on: its later states are NaN
            for v in range(nv):
                f = fin[v]
                uns[v] = uns[v] | (not f)
                dead[v] = dead[v] | (not f)
            for i in range(nx):
                for v in range(nv):
                    traj[k + 1, i, v] = traj[k + 1, i, v] if fin[v] else np.nan
        # ---- per-sample results, trajectories
        for v in range(nv):
            s = c0 + v
            fallback[s] = fbv[v]
            unsolved[s] = uns[v]
            choices[s] = nch[v]
            ambiguous[s] = namb[v]
            lam_min[s] = lmin_s[v]
            w_min[s] = wmin_s[v]
            comp_max[s] = comp_s[v]
        if store_x:
            for v in range(nv):
                for k in range(N + 1):
                    for i in range(nx):
                        x_out[c0 + v, k, i] = traj[k, i, v]
        # fallback samples and the unused lanes add nothing here
        for v in range(V):
            if v >= nv or fbv[v]:
                for k in range(N + 1):
                    for i in range(nx):
                        traj[k, i, v] = 0.0
        # ---- the inequalities (first failure: earliest step, then task order)
        for v in range(nv):
            fk[v] = -1
            fl[v] = -1
        for k in range(N + 1):
            for t in range(istart[k], istart[k + 1]):
                l = ilist[t]
                for v in range(nv):
                    xa[v] = 0.0
                for t2 in range(pat_p[5, l], pat_p[5, l + 1]):
                    j = pat_j[t2]
                    cf = ia[l, j]
                    for v in range(nv):
                        xa[v] += cf * traj[k, j, v]
                th = ithr[l]
                cnt = 0
                for v in range(nv):
                    viol = (xa[v] > th) & (not fbv[v])
                    cnt += 1 if viol else 0
                    first = viol & (fk[v] < 0)
                    fk[v] = k if first else fk[v]
                    fl[v] = l if first else fl[v]
                per_ineq[l] += cnt
        for v in range(nv):
            s = c0 + v
            if fbv[v]:
                first_k[s] = -1
                first_l[s] = -1
                bad[s] = False
            else:
                first_k[s] = fk[v]
                first_l[s] = fl[v]
                bad[s] = uns[v] or fk[v] >= 0
        # ---- partial sums, lane-wise (lane v adds into partial v % _PW)
        nvp = ((nv + _PW - 1) // _PW) * _PW
        for k in range(N + 1):
            for i in range(nx):
                for v0 in range(0, nvp, _PW):
                    for l in range(_PW):
                        psx[k, i, l] += traj[k, i, v0 + l]
                for j in range(i + 1):
                    for v0 in range(0, nvp, _PW):
                        for l in range(_PW):
                            psxx[k, i, j, l] += traj[k, i, v0 + l] * traj[k, j, v0 + l]
    for k in range(N + 1):
        for i in range(nx):
            sum_x[k, i] += ((psx[k, i, 0] + psx[k, i, 1]) + psx[k, i, 2]) + psx[k, i, 3]
            for j in range(i + 1):
                sum_xx[k, i, j] += ((psxx[k, i, j, 0] + psxx[k, i, j, 1]) + psxx[k, i, j, 2]) + psxx[k, i, j, 3]
    return 0


# =====================================================================================
# standard normals: numpy's Generator(SFC64).standard_normal, compiled
# =====================================================================================
#
# ``SFC64`` and the 256-layer ziggurat of ``numpy.random.Generator.standard_normal`` (numpy's
# ``random_standard_normal``: tables ki/wi/fi, the exponential tail beyond r, the wedge test
# with exp), written out so that a block's numbers are generated about three times faster
# than by NumPy itself.  The stream is the same number for number; :func:`standard_normals`
# checks that once against NumPy and uses NumPy if it ever differs.

try:  # numpy's ziggurat tables, as shipped with numba's own port of numpy's Generator
    from numba.np.random._constants import (fi_double as _FI, ki_double as _KI, wi_double as _WI,
                                            ziggurat_nor_inv_r as _NOR_INV_R, ziggurat_nor_r as _NOR_R)
    _ZKI = np.ascontiguousarray(_KI, dtype=np.uint64)
    _ZWI = np.ascontiguousarray(_WI, dtype=np.float64)
    _ZFI = np.ascontiguousarray(_FI, dtype=np.float64)
    _ZR = float(_NOR_R)
    _ZINVR = float(_NOR_INV_R)
    _HAVE_TABLES = _ZKI.shape == (256,) and _ZWI.shape == (256,) and _ZFI.shape == (256,)
except Exception:  # noqa: BLE001 - a numba without them: NumPy generates the numbers
    _HAVE_TABLES = False


@njit(cache=True, inline="always")
def _sfc64_next(s):  # pragma: no cover - numba
    tmp = s[0] + s[1] + s[3]
    s[3] += np.uint64(1)
    s[0] = s[1] ^ (s[1] >> np.uint64(11))
    s[1] = s[2] + (s[2] << np.uint64(3))
    s[2] = ((s[2] << np.uint64(24)) | (s[2] >> np.uint64(40))) + tmp
    return tmp


@njit(cache=True, inline="always")
def _sfc64_double(s):  # pragma: no cover - numba
    return float(_sfc64_next(s) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _sfc64_normals(s, out, ki, wi, fi, zr, zinvr):  # pragma: no cover - numba
    """Fill ``out`` with standard normals from the SFC64 state ``s`` (4 uint64, advanced)."""
    for n in range(out.shape[0]):
        while True:
            r = _sfc64_next(s)
            idx = np.int64(r & np.uint64(0xff))
            r >>= np.uint64(8)
            sign = r & np.uint64(1)
            rabs = (r >> np.uint64(1)) & np.uint64(0x000fffffffffffff)
            x = float(rabs) * wi[idx]
            if sign & np.uint64(1):
                x = -x
            if rabs < ki[idx]:
                out[n] = x
                break
            if idx == 0:
                while True:
                    xx = -zinvr * math.log1p(-_sfc64_double(s))
                    yy = -math.log1p(-_sfc64_double(s))
                    if yy + yy > xx * xx:
                        break
                out[n] = -(zr + xx) if (rabs >> np.uint64(8)) & np.uint64(1) else zr + xx
                break
            if ((fi[idx - 1] - fi[idx]) * _sfc64_double(s) + fi[idx]) < math.exp(-0.5 * x * x):
                out[n] = x
                break


_FAST_OK: list[bool] = []


def _fast_normals_ok() -> bool:
    """Whether the compiled generator reproduces NumPy here (checked once per process)."""
    if not _FAST_OK:
        ok = False
        if _HAVE_TABLES:
            try:
                ss = np.random.SeedSequence(20230523)
                ref = np.random.Generator(np.random.SFC64(ss)).standard_normal(50000)
                got = np.empty(50000)
                state = np.array(np.random.SFC64(ss).state["state"]["state"], dtype=np.uint64)
                _sfc64_normals(state, got, _ZKI, _ZWI, _ZFI, _ZR, _ZINVR)
                ok = bool(np.array_equal(ref, got))
            except Exception:  # noqa: BLE001 - any trouble: NumPy generates the numbers
                ok = False
        _FAST_OK.append(ok)
    return _FAST_OK[0]


def standard_normals(seed_seq: np.random.SeedSequence, n: int, fast: bool | None = None) -> np.ndarray:
    """The first ``n`` numbers of ``Generator(SFC64(seed_seq)).standard_normal()``.

    ``fast`` (default: when verified) generates them with the compiled port; ``False``
    asks NumPy.  Both give the same numbers.
    """
    bitgen = np.random.SFC64(seed_seq)
    out = np.empty(int(n))
    if fast is None:
        fast = _fast_normals_ok()
    if fast:
        state = np.array(bitgen.state["state"]["state"], dtype=np.uint64)
        _sfc64_normals(state, out, _ZKI, _ZWI, _ZFI, _ZR, _ZINVR)
    else:
        np.random.Generator(bitgen).standard_normal(out=out)
    return out
