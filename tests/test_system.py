import numpy as np
import pytest

from sdlcs import SDLCS
from sdlcs.errors import ModelError, ModelTypeError, SdlcsError, ShapeError


def small(**kw):
    base = dict(A=np.eye(2), B=[[0.0], [1.0]], C=[[0.0], [1.0]], g=0.0, D=[[1.0, 0.0]], E=[[0.0]], F=[[1.0]], h=[0.0])
    base.update(kw)
    return SDLCS(**base)


def test_valid_system_and_sizes():
    s = small(W=np.diag([1e-4, 0.0]), std_F=[[1e-5]])
    assert (s.nx, s.nu, s.nc) == (2, 1, 1)
    assert not s.A.flags.writeable
    draws, stds = s.uncertain_entries()
    assert draws == ((("F", 0, 0),),) and np.allclose(stds, [1e-5])


def test_shape_error_names_matrix_shapes_and_fix():
    with pytest.raises(ShapeError) as e:
        small(D=np.ones((1, 3)))
    msg = str(e.value)
    assert msg.startswith("SDLCS 'system': D: must be 1×2") and "got a 1×3 matrix" in msg
    assert "1 row (one per contact: lambda1) and 2 columns (one per state: x1, x2)" in msg
    assert isinstance(e.value, ValueError) and isinstance(e.value, SdlcsError)


def test_wrong_row_count():
    with pytest.raises(ModelError, match="B must have 2 rows"):
        small(B=np.ones((3, 1)))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite(bad):
    with pytest.raises(ModelError, match=rf"A\[x1, x2\]: is {bad!r}; every entry must be a"):
        small(A=[[1.0, bad], [0.0, 1.0]])


def test_entries_are_named_by_the_systems_names():
    names = dict(state_names=["p", "v"], input_names=["push"], contact_names=["wall"])
    with pytest.raises(ModelError, match=r"W: must be symmetric, but W\[p, v\] = 0.5 and W\[v, p\] = 0.0"):
        small(W=[[1.0, 0.5], [0.0, 1.0]], **names)
    with pytest.raises(ModelError, match=r"std_F\[wall, wall\]: is -1e-05, negative"):
        small(std_F=[[-1e-5]], **names)
    with pytest.raises(ShapeError, match=r"1 row \(one per contact: wall\) and 2 columns \(one per state: p, v\)"):
        small(D=[[1.0, 0.0, 0.0]], **names)


def test_symmetry_and_psd_tolerances_are_relative_to_the_largest_entry():
    # the same matrix in other units is accepted or refused alike
    for scale in (1e-8, 1.0, 1e8):
        small(W=scale * np.array([[1.0, 1e-10], [0.0, 1.0]]))  # asymmetry 1e-10 of the largest entry
        with pytest.raises(ModelError, match="symmetric"):
            small(W=scale * np.array([[1.0, 1e-8], [0.0, 1.0]]))
        small(W=scale * np.array([[1.0, 1.0], [1.0, 1.0]]))  # singular, PSD
        with pytest.raises(ModelError, match="positive semidefinite"):
            small(W=scale * np.array([[1.0, 1.0 + 1e-8], [1.0 + 1e-8, 1.0]]))


def test_type_error_for_strings():
    with pytest.raises(ModelTypeError) as e:
        small(A="eye")
    assert isinstance(e.value, TypeError)


def test_covariance_checks():
    with pytest.raises(ModelError, match="symmetric"):
        small(W=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ModelError, match="positive semidefinite"):
        small(W=[[1.0, 0.0], [0.0, -1.0]])


def test_negative_std():
    with pytest.raises(ModelError, match="negative; a standard deviation is >= 0"):
        small(std_F=[[-1e-5]])


def test_shared_groups_validated():
    s = small(F=np.eye(2), D=np.ones((2, 2)), E=np.zeros((2, 1)), C=np.zeros((2, 2)), h=[0, 0],
              std_F=np.diag([1e-4, 1e-4]), shared=[[("F", 0, 0), ("F", 1, 1)]])
    draws, _ = s.uncertain_entries()
    assert draws == ((("F", 0, 0), ("F", 1, 1)),)
    with pytest.raises(ModelError, match="std 0"):
        small(F=np.eye(2), D=np.ones((2, 2)), E=np.zeros((2, 1)), C=np.zeros((2, 2)), h=[0, 0],
              std_F=np.diag([1e-4, 0.0]), shared=[[("F", 0, 0), ("F", 1, 1)]])
    with pytest.raises(ModelError, match="not an index"):
        small(std_F=[[1e-4]], shared=[[("F", 0, 0), ("F", 3, 3)]])


def test_from_continuous_is_explicit_euler():
    Ac = np.array([[0.0, 1.0], [-2.0, -0.5]])
    Bc = np.array([[0.0], [1.0]])
    Cc = np.array([[0.0], [3.0]])
    gc = np.array([0.0, -9.81])
    dt = 0.033
    s = SDLCS.from_continuous(Ac, Bc, Cc, gc, D=[[1.0, 0.0]], E=[[0.5]], F=[[0.1]], h=[0.2], dt=dt,
                              std_Cc=[[0.0], [1.0]])
    np.testing.assert_allclose(s.A, np.eye(2) + dt * Ac)
    np.testing.assert_allclose(s.B, dt * Bc)
    np.testing.assert_allclose(s.C, dt * Cc)
    np.testing.assert_allclose(s.g, dt * gc)
    np.testing.assert_allclose(s.F, [[0.1]])  # algebraic rows are not scaled
    np.testing.assert_allclose(s.std_C, [[0.0], [dt]])
    with pytest.raises(ModelError, match="dt"):
        SDLCS.from_continuous(Ac, Bc, Cc, gc, D=[[1.0, 0.0]], E=[[0.5]], F=[[0.1]], h=[0.2], dt=-1)


def test_presets_match_benchmarks_md():
    import sdlcs

    p = sdlcs.get_preset("cartpole")
    s = p.system
    dt = 0.033
    assert s.A[3, 1] == pytest.approx(dt * 9.81 * 1.1 / 0.5)
    assert s.C[3, 0] == pytest.approx(dt / (0.5 * 0.1)) and s.C[3, 1] == pytest.approx(-dt / (0.05))
    np.testing.assert_allclose(s.D, [[-1, 0.5, 0, 0], [1, -0.5, 0, 0]])
    np.testing.assert_allclose(s.F, np.diag([0.1, 0.1]))
    np.testing.assert_allclose(s.std_F, np.diag([1e-5, 1e-5]))
    np.testing.assert_allclose(np.diag(s.W), [4e-8, 4e-8, 0, 0])
    b = sdlcs.get_preset("sliding_box").system
    np.testing.assert_allclose(b.F, [[0, -1, -1], [1, 1, -1], [1, -1, 1]])
    np.testing.assert_allclose(b.h, [0.981, 0, 0])
    np.testing.assert_allclose(b.std_h, [9.81e-5, 0, 0])
    d = sdlcs.get_preset("dual_manipulators")
    assert d.system.shared == ((("F", 0, 0), ("F", 1, 1)),)
    assert d.system.C[1, 0] == pytest.approx(dt / 4)
    assert d.task.M == 50 and d.task.eps == 0.0042
    np.testing.assert_allclose(d.system.std_h, [0, 0, 9.81e-4, 0, 0])  # μ enters h_γ = μ m g
