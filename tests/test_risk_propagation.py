import numpy as np
import pytest
from scipy.stats import norm

import sdlcs
from sdlcs.formulations.common import prepare
from sdlcs.model.propagation import contact_std, propagate_covariance
from sdlcs.model.risk import complementarity_margins, lemma_iv1, state_margin


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators"])
def test_margins_match_scipy_ppf(name):
    p = sdlcs.get_preset(name)
    for delta in p.table_deltas:
        t = p.task.with_delta(delta)
        m = prepare(p.system, t)
        N, nc = t.N, p.system.nc
        assert m.zeta == pytest.approx(norm.ppf(1 - delta / (4 * N * nc)), rel=1e-12)
        assert m.eta == pytest.approx(norm.ppf(1 - delta / (2 * N * nc)), rel=1e-12)
        np.testing.assert_allclose(m.alpha, norm.ppf(1 - m.ineq.share * delta), rtol=1e-12)


def test_state_margin_vs_ppf():
    r = np.array([1e-6, 1e-3, 0.01, 0.2, 0.5])
    np.testing.assert_allclose(state_margin(r), norm.ppf(1 - r), rtol=1e-10)
    z, e = complementarity_margins(r)
    np.testing.assert_allclose(z, norm.ppf(1 - r / 2), rtol=1e-10)
    np.testing.assert_allclose(e, norm.ppf(1 - r), rtol=1e-10)


def test_propagation_matches_direct_loop():
    rng = np.random.default_rng(3)
    p = sdlcs.get_preset("dual_manipulators")
    s = p.system.replace(std_C=rng.uniform(0, 1e-3, size=p.system.C.shape))
    lam_wc = rng.uniform(0, 3, size=s.nc)
    S0 = np.diag(rng.uniform(0, 1e-4, size=s.nx))
    got = propagate_covariance(s, S0, 7, lam_wc)
    S = S0.copy()
    for k in range(7):
        assert np.allclose(got[k], S, atol=1e-15)
        Scl = np.zeros((s.nx, s.nx))
        for i in range(s.nx):
            Scl[i, i] = sum(s.std_C[i, j] ** 2 * lam_wc[j] ** 2 for j in range(s.nc))
        S = s.A @ S @ s.A.T + Scl + s.W
    assert np.allclose(got[7], S, atol=1e-15)
    psi = contact_std(s, got, lam_wc, "full")
    for k in range(7):
        for i in range(s.nc):
            var = s.D[i] @ got[k] @ s.D[i] + sum(s.std_F[i, j] ** 2 * lam_wc[j] ** 2 for j in range(s.nc)) + s.std_h[i] ** 2
            assert psi[k, i] == pytest.approx(np.sqrt(var), rel=1e-12, abs=1e-300)


def test_lemma_iv1():
    eps, psi = 0.002, np.array([1e-5, 1e-3, 0.0])
    th_c, th_f = lemma_iv1(eps, psi, ybar_max=np.array([0.1, 0.0, 0.0]))
    assert th_c[1] == pytest.approx(2 * (1 - norm.cdf(eps / (2 * 1e-3))))
    assert th_f[1] == pytest.approx(1 - norm.cdf((0.0 - eps) / 1e-3))
    assert th_c[2] == 0.0 and th_f[2] == 1.0  # ψ = 0: contact always, no contact never (ȳ_max < ε)
    # at θ just above the bound the contact mode's deterministic form is non-empty
    theta = th_c[1] * 1.0001
    zeta, _ = complementarity_margins(theta)
    assert eps - 2 * zeta * psi[1] > 0
    zeta, _ = complementarity_margins(th_c[1] * 0.999)
    assert eps - 2 * zeta * psi[1] < 0


def test_covariance_overflow_is_a_clear_model_error():
    """An exploding Σ_x (eq. 13b) is reported with the step and the spectral radius, not a numpy warning."""
    import warnings

    import sdlcs
    from sdlcs.errors import ModelError
    from sdlcs.model.propagation import propagate_covariance

    s = sdlcs.SDLCS(A=[[1e200]], B=[[0.0]], C=[[0.0]], g=[0.0], D=[[1.0]], E=[[0.0]], F=[[1.0]], h=[0.0], W=[[1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may escape
        with pytest.raises(ModelError, match=r"overflows at step 1 of 5.*spectral radius of A = 1e\+200"):
            propagate_covariance(s, np.eye(1), 5, np.zeros(1))
