"""The shape operators and the shape error for 3-D teams (shapes (n, 3), q = (x1, y1, z1, ...))."""

import numpy as np
import pytest

from sdpteam.coordinator.shape import (fixed_orientation_operator, fixed_orientation_target, rotation,
                                       rotation3, shape_error, shape_operator, shape_operator_sparse,
                                       validate_shape)
from sdpteam.errors import InvalidInput


def nullity(A):
    """The dimension of the kernel of A (rows, cols): rank by SVD, relative tolerance 1e-9."""
    if A.shape[0] == 0:
        return A.shape[1]
    sv = np.linalg.svd(A, compute_uv=False)
    return A.shape[1] - int((sv > 1e-9 * sv.max()).sum())


def operator_class_member(shape, rng, beta=None):
    """A configuration in the operator's class: the shape's xy yawed, scaled by c > 0 and
    translated; its z scaled by beta (any sign; random if None) and translated."""
    c = rng.uniform(0.1, 10)
    beta = rng.uniform(-10, 10) if beta is None else beta
    xy = c * shape[:, :2] @ rotation(rng.uniform(-np.pi, np.pi)).T
    return np.column_stack([xy, beta * shape[:, 2]]) + rng.normal(size=3) * 5


def similar(shape, rng):
    """A configuration similar to the shape: yawed, scaled uniformly by s > 0, translated."""
    return rng.uniform(0.1, 10) * shape @ rotation3(rng.uniform(-np.pi, np.pi)).T + rng.normal(size=3) * 5


def about_x(angle):
    """The rotation by ``angle`` about the horizontal x axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def relative_residual(A, q):
    return np.linalg.norm(A @ q.reshape(-1)) / max(1.0, np.abs(q).max())


def spread(q):
    return np.abs(q - q.mean(axis=0)).max()


@pytest.mark.parametrize("n", [3, 4, 5, 8, 12])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_kernel_is_six_dimensional_and_holds_the_class(n, seed):
    rng = np.random.default_rng(seed)
    shape = rng.normal(size=(n, 3)) * 3
    A = shape_operator(shape)
    assert A.shape == (3 * n - 6, 3 * n)
    # 2 xy translations + complex xy scale (2) + z translation + beta
    assert nullity(A) == 6
    for beta in (None, 1.0, -1.0, 0.0, -7.5):  # negative beta: the documented vertical flip
        q = operator_class_member(shape, rng, beta)
        assert relative_residual(A, q) < 1e-9
    q = similar(shape, rng)  # the true similarity class is inside the kernel
    assert relative_residual(A, q) < 1e-9


@pytest.mark.parametrize("n", [3, 5, 9])
@pytest.mark.parametrize("seed", [10, 11, 12])
def test_configurations_outside_the_class_are_rejected(n, seed):
    rng = np.random.default_rng(seed)
    shape = rng.normal(size=(n, 3))
    A = shape_operator(shape)
    perturbed = operator_class_member(shape, rng) + 0.1 * rng.normal(size=shape.shape)
    assert relative_residual(A, perturbed) > 1e-3
    mirrored = operator_class_member(shape * np.array([1, -1, 1]), rng)
    assert np.linalg.norm(A @ mirrored.reshape(-1)) > 1e-3 * spread(mirrored)
    for angle in (np.pi / 2, 0.8):
        tilted = operator_class_member(shape @ about_x(angle).T, rng)
        assert np.linalg.norm(A @ tilted.reshape(-1)) > 1e-3 * spread(tilted)


@pytest.mark.parametrize("n", [3, 6])
def test_a_flat_shape_has_a_five_dimensional_kernel(n):
    rng = np.random.default_rng(20)
    shape = np.column_stack([rng.normal(size=(n, 2)), np.full(n, 1.3)])
    A = shape_operator(shape)
    assert A.shape == (3 * n - 5, 3 * n)
    assert nullity(A) == 5
    q = operator_class_member(shape, rng)  # beta * constant height: a vertical translation only
    assert relative_residual(A, q) < 1e-9
    tilted = q + np.column_stack([np.zeros((n, 2)), 0.5 * q[:, 0]])  # z now varies with x
    assert relative_residual(A, tilted) > 1e-3


def test_points_sharing_xy_need_no_division_by_zero():
    """Stacked points, among them points 0 and 1 (the planar operator's reference pair)."""
    rng = np.random.default_rng(30)
    shape = rng.normal(size=(7, 3))
    shape[1, :2] = shape[0, :2]
    shape[5, :2] = shape[3, :2]
    A = shape_operator(shape)
    assert np.isfinite(A).all() and A.shape == (15, 21)
    assert nullity(A) == 6
    for beta in (None, -2.0):
        assert relative_residual(A, operator_class_member(shape, rng, beta)) < 1e-9
    mirrored = operator_class_member(shape * np.array([1, -1, 1]), rng)
    assert np.linalg.norm(A @ mirrored.reshape(-1)) > 1e-3 * spread(mirrored)


def test_a_vertical_column_keeps_its_xy():
    rng = np.random.default_rng(40)
    n = 5
    shape = np.column_stack([np.full(n, 1.5), np.full(n, -2.0), rng.normal(size=n)])
    A = shape_operator(shape)
    assert A.shape == (3 * n - 4, 3 * n) and np.isfinite(A).all()
    assert nullity(A) == 4  # xy translations, z translation, beta
    for beta in (None, -3.0):
        assert relative_residual(A, operator_class_member(shape, rng, beta)) < 1e-9
    spread_out = shape + np.column_stack([rng.normal(size=(n, 2)), np.zeros(n)])
    assert relative_residual(A, spread_out) > 1e-3


def test_one_and_two_robots():
    assert shape_operator(np.array([[1.0, 2.0, 3.0]])).shape == (0, 3)
    # two points with distinct xy and heights: every configuration is in the class
    assert shape_operator(np.array([[0.0, 0, 0], [1, 2, 3]])).shape == (0, 6)
    # two at the same height: they must stay level
    A = shape_operator(np.array([[0.0, 0, 1], [1, 2, 1]]))
    assert A.shape == (1, 6) and nullity(A) == 5
    assert relative_residual(A, np.array([[4.0, 1, 7], [-3, 2, 7]])) < 1e-12
    assert relative_residual(A, np.array([[4.0, 1, 7], [-3, 2, 6]])) > 0.1
    # two stacked: they must share their xy
    A = shape_operator(np.array([[1.0, 2, 0], [1, 2, 3]]))
    assert A.shape == (2, 6) and nullity(A) == 4
    assert relative_residual(A, np.array([[5.0, -1, 2], [5, -1, -4]])) < 1e-12
    assert relative_residual(A, np.array([[5.0, -1, 2], [5, 0, -4]])) > 0.1


@pytest.mark.parametrize("kind", ["generic", "flat", "stacked", "column"])
def test_operator_does_not_depend_on_the_shape_scale_or_position(kind):
    rng = np.random.default_rng(50)
    shape = rng.normal(size=(6, 3))
    if kind == "flat":
        shape[:, 2] = 0.4
    elif kind == "stacked":
        shape[1, :2] = shape[0, :2]
    elif kind == "column":
        shape[:, :2] = [0.3, 0.9]
    A = shape_operator(shape)
    np.testing.assert_allclose(A, shape_operator(3.7 * shape), atol=1e-12)
    np.testing.assert_allclose(A, shape_operator(shape + [10.0, -4.0, 2.0]), atol=1e-12)


def test_the_3d_operator_is_sparse_and_its_memory_linear():
    import tracemalloc

    rng = np.random.default_rng(60)
    shape = rng.normal(size=(40, 3))
    S = shape_operator_sparse(shape)
    assert S.shape == (114, 120) and S.nnz <= 6 * S.shape[0]
    np.testing.assert_array_equal(S.toarray(), shape_operator(shape))
    big = rng.uniform(0, 100, (5000, 3))
    tracemalloc.start()
    try:
        A = shape_operator_sparse(big)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert A.shape == (14994, 15000) and A.nnz <= 6 * A.shape[0] and peak < 20e6, peak
    q = big @ rotation3(0.7).T * 2.5 + [3.0, -1.0, 4.0]
    assert np.abs(A @ q.reshape(-1)).max() < 1e-9 * np.abs(q).max()


def test_rotation3_is_a_yaw():
    R = rotation3(0.9)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(R[:2, :2], rotation(0.9))
    np.testing.assert_array_equal(R @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [np.cos(0.9), np.sin(0.9), 0.0])


def test_fixed_orientation_zero_exactly_at_that_yaw_and_scale():
    rng = np.random.default_rng(70)
    shape = rng.normal(size=(6, 3))
    theta = 0.7
    C, c = fixed_orientation_operator(shape, theta)
    assert C.shape == (18, 18) and c.shape == (18,)
    np.testing.assert_allclose(c, fixed_orientation_target(shape, theta))

    def best_disparity(q):  # min over alpha of |C q - alpha c|
        d = C @ q.reshape(-1)
        return np.linalg.norm(d - (d @ c) / (c @ c) * c)

    for alpha in (0.3, 1.0, 2.5):
        q = alpha * shape @ rotation3(theta).T + np.array([3.0, -1.0, 2.0])
        assert np.linalg.norm(C @ q.reshape(-1) - alpha * c) < 1e-10
        assert best_disparity(alpha * shape @ rotation3(theta + 0.5).T) > 1e-3
        # the exact similarity class: no vertical flip or stretch, unlike the shape operator
        assert best_disparity(q * np.array([1, 1, -1])) > 1e-3
        assert best_disparity(q * np.array([1, 1, 2])) > 1e-3
    # the disparity is the centred positions minus alpha times the centred, yawed shape
    q, alpha = rng.normal(size=(6, 3)), 1.7
    centred = shape - shape.mean(axis=0)
    turned = (centred[:, 0] + 1j * centred[:, 1]) * np.exp(1j * theta)
    expected = (q - q.mean(axis=0)) - alpha * np.column_stack([turned.real, turned.imag, centred[:, 2]])
    np.testing.assert_allclose(C @ q.reshape(-1) - alpha * c, expected.reshape(-1), atol=1e-12)


@pytest.mark.parametrize("n", [3, 5, 10])
def test_shape_error_is_zero_on_the_similarity_class(n):
    rng = np.random.default_rng(80 + n)
    for _ in range(10):
        shape = rng.normal(size=(n, 3))
        assert shape_error(similar(shape, rng), shape) < 1e-12
        # the same with beta = scale, built as the operator's class member
        yaw, scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 10)
        xy = scale * shape[:, :2] @ rotation(yaw).T
        q = np.column_stack([xy, scale * shape[:, 2]]) + [1.0, 2.0, 3.0]
        assert shape_error(q, shape) < 1e-12


@pytest.mark.parametrize("seed", [90, 91, 92, 93])
def test_shape_error_sees_flips_and_tilts(seed):
    rng = np.random.default_rng(seed)
    shape = rng.normal(size=(6, 3))
    assert shape_error(similar(shape * np.array([1, 1, -1]), rng), shape) > 0.1
    assert shape_error(similar(shape @ about_x(np.pi / 2).T, rng), shape) > 0.1
    # a vertical stretch is not similar either (the shape operator admits it)
    assert shape_error(shape * np.array([1, 1, 3]), shape) > 0.1


def test_shape_error_never_fits_a_negative_scale():
    """Upside down, a tall and thin shape is best fitted by nothing (scale 0, error 1): a negative
    scale would fit it better, but that is a point reflection, not a similarity."""
    shape = np.array([[0.0, 0, 0], [0.1, 0, 1], [0, 0.1, 2], [-0.1, 0, 3]])
    assert shape_error(shape * np.array([1, 1, -1]), shape) == pytest.approx(1.0, rel=1e-12)


def test_shape_error_is_scale_free_and_at_most_one():
    rng = np.random.default_rng(100)
    for _ in range(20):
        shape, q = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
        e = shape_error(q, shape)
        assert 0.05 < e <= 1.0 + 1e-12
        for k in (1e-3, 4.2, 1e4):
            assert shape_error(k * q + [5.0, -2.0, 1.0], shape) == pytest.approx(e, rel=1e-10)
            assert shape_error(q, k * shape) == pytest.approx(e, rel=1e-10)
    assert shape_error(np.ones((4, 3)), rng.normal(size=(4, 3))) == 1.0


def test_shape_error_is_the_best_fit_over_yaw_and_scale():
    """The closed form against a brute-force search over yaw (scale fitted per yaw)."""
    rng = np.random.default_rng(110)
    yaws = np.linspace(-np.pi, np.pi, 7201)
    for _ in range(5):
        shape, q = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
        P = (q - q.mean(axis=0)).reshape(-1)
        S = shape - shape.mean(axis=0)
        best = np.inf
        for yaw in yaws:
            T = (S @ rotation3(yaw).T).reshape(-1)
            scale = max(0.0, (P @ T) / (T @ T))
            best = min(best, np.linalg.norm(P - scale * T))
        e = shape_error(q, shape)
        assert e <= best / np.linalg.norm(P) + 1e-12
        assert e == pytest.approx(best / np.linalg.norm(P), abs=1e-5)


def test_shape_error_of_a_level_team_is_its_planar_error():
    rng = np.random.default_rng(120)
    shape, q = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    flat = np.column_stack([shape, np.zeros(5)])
    assert shape_error(np.column_stack([q, np.full(5, 2.0)]), flat) == pytest.approx(shape_error(q, shape),
                                                                                    rel=1e-12)


def test_planar_shape_error_unchanged():
    """Values of the planar shape_error before 3-D support, for the same inputs."""
    tri = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 1.5]])
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    pent = np.array([[0.3, -1.2], [2.1, 0.4], [1.7, 2.2], [-0.6, 1.9], [-1.4, 0.1]])
    cases = [
        (tri * [1, -1], tri, 0.9447549859466604),
        (np.array([[1.0, 1.0], [-1.0, 2.0], [0.0, -3.0]]), tri, 0.41628770645486823),
        (np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.0], [0.0, 2.0]]), square, 0.42640143271122083),
        (pent[[1, 0, 2, 3, 4]], pent, 0.7598516355561941),
        (np.zeros((5, 2)), pent, 1.0),
        (np.column_stack([np.arange(5.0), np.zeros(5)]), pent, 0.8210402808980463),
    ]
    for q, shape, known in cases:
        assert shape_error(q, shape) == pytest.approx(known, rel=1e-12, abs=0)


def test_shape_error_refuses_mixed_dimensions():
    with pytest.raises(InvalidInput, match=r"\(4, 2\).*\(4, 3\)"):
        shape_error(np.zeros((4, 2)), np.ones((4, 3)))


def test_validate_shape_in_3d():
    rng = np.random.default_rng(130)
    s = validate_shape(rng.normal(size=(5, 3)).tolist(), 5)
    assert s.shape == (5, 3) and s.dtype == float
    assert validate_shape(rng.normal(size=(5, 3)), 5, dim=3).shape == (5, 3)
    with pytest.raises(InvalidInput, match=r"expected 5 points of 2 or 3 coordinates \(one per robot\), "
                                           r"got array \(5, 4\)"):
        validate_shape(np.zeros((5, 4)), 5)
    with pytest.raises(InvalidInput, match="expected 5 points of 3 coordinates"):
        validate_shape(np.zeros((4, 3)), 5, dim=3)
    with pytest.raises(InvalidInput, match="the team is 3-D, its shape points need 3 coordinates, got 2"):
        validate_shape(rng.normal(size=(5, 2)), 5, dim=3)
    with pytest.raises(InvalidInput, match="the team is 2-D, its shape points need 2 coordinates, got 3"):
        validate_shape(rng.normal(size=(5, 3)), 5, dim=2)
    with pytest.raises(InvalidInput, match="finite"):
        validate_shape(np.array([[0.0, 0, 0], [1, 1, np.nan]]), 2)


def test_coincident_3d_points_refused_stacked_points_accepted():
    stacked = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 2]])  # points 0 and 2 share xy only
    np.testing.assert_array_equal(validate_shape(stacked, 3), stacked)
    with pytest.raises(InvalidInput, match="points 0 and 2 coincide"):
        shape_operator(np.array([[0.0, 0, 2], [1, 0, 0], [0, 0, 2]]))
