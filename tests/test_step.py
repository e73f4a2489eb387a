"""The one LCS step function (sdlcs.evaluation.step.lcs_step), eq. (3) with the exact LCP."""

from __future__ import annotations

import numpy as np
import pytest

from sdlcs import SDLCS
from sdlcs.errors import ShapeError
from sdlcs.evaluation.step import lcs_step


def step_system() -> SDLCS:
    """Two contacts, F not a P-matrix (several solutions for some q), C with zeros."""
    return SDLCS(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=[[0.0, 0.01], [0.1, -0.1]], g=[0.0, -0.01],
                 D=[[1.0, 0.0], [0.0, 1.0]], E=[[0.5], [-0.5]], F=[[1.0, 2.0], [2.0, 1.0]], h=[0.1, -0.2],
                 name="step")


def test_lcs_step_is_eq3_with_the_exact_lcp():
    from sdlcs.evaluation.lcp import solve_lcp
    from sdlcs.evaluation.step import lcs_step

    s = step_system()
    rng = np.random.default_rng(0)
    S = 200
    x, u = rng.normal(size=(S, 2)), rng.normal(size=(S, 1))
    v, w = 1e-2 * rng.normal(size=(S, 2)), 1e-2 * rng.normal(size=(S, 2))
    prefer = rng.random((S, 2)) < 0.5
    st = lcs_step(s, x, u, v=v, w=w, prefer=prefer)
    assert st.ok.all() and not st.dead.any() and not st.unsolved.any()
    for i in range(S):
        q = s.D @ x[i] + s.E @ u[i] + s.h + v[i]
        r = solve_lcp(s.F, q, prefer=prefer[i], C=s.C)
        np.testing.assert_allclose(st.lam[i], r.lam, rtol=1e-12, atol=1e-12)
        assert st.basis[i] == r.basis
        xn = s.A @ x[i] + s.B @ u[i] + s.C @ r.lam + s.g + w[i]
        np.testing.assert_allclose(st.x[i], xn, rtol=1e-12, atol=1e-12)
    assert (st.lcp.n_solutions > 1).any()  # the choice rule was needed somewhere


def test_lcs_step_shared_and_per_sample_arguments_give_the_same_bits():
    from sdlcs.evaluation.step import lcs_step

    s = step_system()
    rng = np.random.default_rng(1)
    S = 64
    x, u = rng.normal(size=(S, 2)), rng.normal(size=1)
    ref = lcs_step(s, x, u)
    per = lcs_step(s, x, np.tile(u, (S, 1)), h=np.tile(s.h, (S, 1)), F=np.tile(s.F, (S, 1, 1)),
                   C=np.tile(s.C, (S, 1, 1)), shift=np.zeros((S, 2)))
    for key in ("x", "lam", "ok", "basis", "dead"):
        np.testing.assert_array_equal(getattr(ref, key), getattr(per, key))
    one = [lcs_step(s, x[i:i + 1], u, warm=ref.basis[i:i + 1]) for i in range(0, S, 7)]
    np.testing.assert_array_equal(np.concatenate([o.x for o in one]), ref.x[::7])  # samples are independent


def test_lcs_step_keeps_non_finite_and_dead_samples_out():
    import warnings

    from sdlcs.evaluation.step import lcs_step

    s = step_system()
    # finite; NaN and inf states (non-finite q); finite q whose next state overflows; dead before
    x = np.array([[0.1, 0.2], [np.nan, 0.0], [np.inf, 1.0], [1.7e308, 1.7e308], [0.3, -0.1]])
    dead = np.array([False, False, False, False, True])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # diverging samples raise no warning
        st = lcs_step(s, x, [0.0], dead=dead)
    np.testing.assert_array_equal(st.ok, [True, False, False, True, False])
    np.testing.assert_array_equal(st.dead, [False, True, True, True, True])
    np.testing.assert_array_equal(st.unsolved, [False, True, True, True, True])
    assert np.isfinite(st.x[0]).all() and np.isnan(st.x[1:]).all()
    np.testing.assert_array_equal(st.lam[[1, 2, 4]], 0.0)
    np.testing.assert_array_equal(st.basis[[1, 2, 4]], -1)
    np.testing.assert_array_equal(st.x[0], lcs_step(s, x[:1], [0.0]).x[0])


def test_lcs_step_clips_lambda_before_the_update_and_checks_shapes():
    from sdlcs.errors import ShapeError
    from sdlcs.evaluation.step import lcs_step

    s = step_system()
    x = np.array([[-3.0, -3.0]])  # deep in contact: large forces
    free = lcs_step(s, x, [0.0])
    cap = np.array([0.5, 0.5])
    st = lcs_step(s, x, [0.0], lam_max=cap)
    assert free.lam.max() > 0.5
    np.testing.assert_array_equal(st.lam, np.clip(free.lam, 0.0, cap))
    np.testing.assert_allclose(st.x[0], s.A @ x[0] + s.C @ st.lam[0] + s.g, rtol=1e-12, atol=1e-15)
    for kw, name in (({"h": np.zeros(3)}, "h"), ({"F": np.eye(3)}, "F"), ({"C": np.zeros((2, 2, 2))}, "C"),
                     ({"v": np.zeros((2, 2))}, "v"), ({"dead": [True, False]}, "dead")):
        with pytest.raises(ShapeError, match=name):
            lcs_step(s, x, [0.0], **kw)
    with pytest.raises(ShapeError, match="x must"):
        lcs_step(s, x[0], [0.0])
    with pytest.raises(ShapeError, match="u must"):
        lcs_step(s, x, [0.0, 1.0])
