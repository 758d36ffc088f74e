"""Down-hand angles (sec. 8.1, eq. 25-28): the closed form against the positioner's forward
kinematics, a brute-force grid, paths around a part and the singular directions.

Every check runs the returned angles through the model's own chain (``faceplate``), not through
the closed form's axes, so an error in how the solver reads the chain shows.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.kinematics.chain import SerialChain
from engine.positioners.catalog import load_positioner
from engine.positioners.down_hand import branch_count, down_hand_angles, gravity_deviation
from engine.positioners.model import PositionerModel
from engine.positioners.parametric import TiltRotateGeometry, parametric

DEG = np.pi / 180.0
DOWN = np.array([0.0, 0.0, -1.0])


def _pose(R: np.ndarray, p: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _skewed_table() -> PositionerModel:
    """A 2-axis table whose axes meet at 60 degrees, with turned joint origins and faceplate:
    nothing of the usual tilt-rotate layout for the solver to lean on."""
    r = Rotation.from_euler
    origins = np.stack(
        [
            _pose(r("xyz", [0.2, -0.1, 0.4]).as_matrix(), (0.1, 0.0, 0.8)),
            _pose(r("xyz", [-0.3, 0.5, 0.2]).as_matrix(), (0.0, 0.15, 0.1)),
        ]
    )
    axes = np.array([[1.0, 0.0, 0.0], [np.cos(60 * DEG), np.sin(60 * DEG), 0.0]])
    chain = SerialChain(origins, axes, _pose(r("zyx", [0.7, 0.1, -0.2]).as_matrix(), (0, 0, 0.05)))
    return PositionerModel(
        id="skewed",
        name="skewed",
        source="test",
        chain=chain,
        lower=np.array([-4.0, -13.0]),
        upper=np.array([4.0, 13.0]),
        velocity=np.ones(2),
        payload_kg=None,
        joint_names=("a", "b"),
    )


TABLES = {
    "abb_irbp_a250": load_positioner("abb_irbp_a250"),
    "tight": parametric(
        TiltRotateGeometry(
            0.9, 0.2, 0.05, 0.5, (-135 * DEG, -2 * np.pi), (135 * DEG, 2 * np.pi), (1, 1)
        )
    ),
    "skewed": _skewed_table(),
}


def _reached(
    model: PositionerModel, R_base: np.ndarray, theta: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """``R_base @ R_faceplate(theta) @ u`` by the chain: ``(B, S, 3)``."""
    R = model.faceplate(theta)[..., :3, :3]
    return np.einsum("bij,bsjk,sk->bsi", R_base[:, :3, :3], R, u)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def _fits(model: PositionerModel, trajectory: np.ndarray, j: int) -> bool:
    """Whether some whole-turn copy of joint j's trajectory ``(S,)`` lies within its limits."""
    return any(
        np.all(trajectory + 2 * np.pi * k >= model.lower[j] - 1e-12)
        and np.all(trajectory + 2 * np.pi * k <= model.upper[j] + 1e-12)
        for k in range(-4, 5)
    )


@pytest.mark.parametrize("table", sorted(TABLES))
def test_forward_check_on_both_branches(table: str) -> None:
    """(a) u built from known angles: both branches put it exactly on gravity; they differ; a
    trajectory that has a copy within the limits is returned inside them."""
    model = TABLES[table]
    rng = np.random.default_rng(11)
    for trial in range(12):
        R_base = Rotation.random(1, random_state=trial).as_matrix()
        truth = rng.uniform(-np.pi, np.pi, (25, 2))
        R_true = model.faceplate(truth)[:, :3, :3]
        u = np.einsum("sji,j->si", R_true, R_base[0].T @ DOWN)
        solutions = []
        for branch in (0, 1):
            theta, deviation = down_hand_angles(model, R_base, u, DOWN, branch)
            assert np.all(np.isfinite(theta)) and np.all(deviation == 0.0)
            assert np.abs(_reached(model, R_base, theta, u) - DOWN).max() < 1e-9
            for j in range(2):
                if _fits(model, theta[0, :, j], j):
                    inside = (theta[0, :, j] >= model.lower[j]) & (theta[0, :, j] <= model.upper[j])
                    assert np.all(inside), (table, trial, branch, j)
            solutions.append(theta)
        assert np.abs(solutions[0] - solutions[1]).max() > 1e-3


def test_batch_of_upright_bases_and_branch_per_placement() -> None:
    """A tilt-rotate table on the floor reaches every direction down-hand; a batch with one
    branch per placement gives each placement its branch's answer."""
    model = TABLES["abb_irbp_a250"]
    yaw = np.linspace(-3.0, 3.0, 7)
    R_base = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    u = Rotation.random(40, random_state=5).apply([0.0, 0.0, 1.0])
    branch = np.array([0, 1, 0, 1, 1, 0, 0])
    theta, deviation = down_hand_angles(model, R_base, u, DOWN, branch)
    assert theta.shape == (7, 40, 2) and deviation.shape == (7, 40)
    assert np.all(deviation == 0.0)
    assert np.abs(_reached(model, R_base, theta, u) - DOWN).max() < 1e-9
    for b in range(7):
        alone, _ = down_hand_angles(model, R_base[b : b + 1], u, DOWN, int(branch[b]))
        assert np.allclose(alone[0], theta[b], atol=1e-12)


def _grid_deviation(
    model: PositionerModel, R_base: np.ndarray, u: np.ndarray, step: float
) -> float:
    """Smallest angle to gravity over a grid of both angles, by the chain's frames: the
    faceplate's rotation is link 1's (t1 only) times link 1 -> faceplate (t2 only)."""
    t = np.arange(-np.pi, np.pi, step)
    zeros = np.zeros_like(t)
    link1 = model.frames(np.stack([t, zeros], axis=1))[:, 1, :3, :3]
    frames2 = model.frames(np.stack([zeros, t], axis=1))
    relative = np.linalg.inv(frames2[:, 1, :3, :3]) @ frames2[:, -1, :3, :3]
    w = relative @ u  # (T2, 3): u in link 1
    g1 = np.einsum("aji,j->ai", link1, R_base.T @ DOWN)  # (T1, 3): gravity in link 1
    return float(np.arccos(np.clip((g1 @ w.T).max(), -1.0, 1.0)))


@pytest.mark.parametrize("table", ["abb_irbp_a250", "skewed"])
def test_no_grid_point_beats_the_returned_deviation(table: str) -> None:
    """(b) On a 0.25 degree grid of both angles no point comes closer to gravity than the
    returned angles minus the grid's bound (a grid point is within 0.125 degrees of the optimum
    in each angle, so its direction within 0.25 degrees), unreachable cases included; and the
    returned angles reach the returned deviation."""
    model = TABLES[table]
    step = 0.25 * DEG
    rng = np.random.default_rng(2)
    unreachable = 0
    for trial in range(16):
        R_base = Rotation.random(1, random_state=100 + trial).as_matrix()
        u = rng.normal(size=(1, 3))
        u /= np.linalg.norm(u)
        for branch in (0, 1):
            theta, deviation = down_hand_angles(model, R_base, u, DOWN, branch)
            reached = _angle(_reached(model, R_base, theta, u), DOWN)
            assert reached[0, 0] == pytest.approx(deviation[0, 0], abs=1e-9)
        grid = _grid_deviation(model, R_base[0], u[0], step)
        assert grid >= deviation[0, 0] - step
        assert grid <= deviation[0, 0] + step
        unreachable += deviation[0, 0] > 1e-3
    assert unreachable >= 2  # the draw has cases with no exact solution


def test_turntable_closest_angle_by_brute_force() -> None:
    """A turntable turns u about its axis: the closest direction to gravity, by a 0.05 degree
    scan, and exact down-hand where u and gravity make the same angle with the axis."""
    model = load_positioner("yaskawa_msr355")
    assert branch_count(model) == 1
    R_base = Rotation.random(6, random_state=8).as_matrix()
    u = Rotation.random(15, random_state=9).apply([0.0, 0.0, 1.0])
    theta, deviation = down_hand_angles(model, R_base, u, DOWN)
    scan = np.arange(-np.pi, np.pi, 0.05 * DEG)[:, None]
    R_scan = model.faceplate(scan)[:, :3, :3]
    for b in range(6):
        d = np.einsum("ij,tjk,sk->tsi", R_base[b], R_scan, u)
        best = _angle(d, DOWN).min(axis=0)
        assert np.all(best >= deviation[b] - 0.05 * DEG) and np.all(
            best <= deviation[b] + 0.05 * DEG
        )
    reached = _angle(_reached(model, R_base, theta, u), DOWN)
    assert np.allclose(reached, deviation, atol=1e-9)
    # u at gravity's polar angle about the axis (v turned about it): exact.
    tilted = Rotation.from_euler("x", [[0.6]]).as_matrix()
    v = tilted[0].T @ DOWN
    u_exact = Rotation.from_euler("z", np.linspace(0, 6, 9)[:, None]).apply(v)
    theta, deviation = down_hand_angles(model, tilted, u_exact, DOWN)
    assert np.all(deviation < 1e-12)
    assert np.abs(_reached(model, tilted, theta, u_exact) - DOWN).max() < 1e-9


def _around_a_box(laps: float, samples: int, climb: float) -> np.ndarray:
    """Approach axes of a seam spiralling around a box's four side faces: u = -n of the face
    it is on, the faces' normals +x, +y, -x, -y interpolated through the corners, tipped by
    ``climb`` towards the top as the seam rises (faceplate coordinates, a fixture turned 20
    degrees about x and 30 about z)."""
    s = np.linspace(0.0, laps * 4.0, samples)  # face index along the path
    face, frac = np.floor(s).astype(int) % 4, s - np.floor(s)
    normals = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    corner = np.clip((frac - 0.8) / 0.2, 0.0, 1.0)[:, None]  # turn the last 20 % of a face
    n = (1 - corner) * normals[face] + corner * normals[(face + 1) % 4]
    n[:, 2] = climb
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    fixture = Rotation.from_euler("zx", [30.0, 20.0], degrees=True).as_matrix()
    return -n @ fixture.T


@pytest.mark.parametrize("table", ["abb_irbp_a250", "tight", "skewed"])
def test_continuous_along_a_spiral_around_the_part(table: str) -> None:
    """(c) Two laps around the part's side faces: no angle jumps between neighbours. A jump
    (a lost turn, a branch flip) stays when the path is sampled twice as finely; a continuous
    trajectory's largest step halves. The rotation axis runs on past +-pi (unwrapped), and the
    path is down-hand wherever the table can make it so."""
    model = TABLES[table]
    R_base = Rotation.from_euler("zyx", [[0.4, 0.0, 0.0], [-2.0, 0.05, -0.03]]).as_matrix()
    largest = []
    for samples in (801, 1601):
        u = _around_a_box(2.0, samples, climb=0.15)
        for branch in (0, 1):
            theta, deviation = down_hand_angles(model, R_base, u, DOWN, branch)
            largest.append(np.abs(np.diff(theta, axis=1)).max(axis=(1, 2)))
            reached = _angle(_reached(model, R_base, theta, u), DOWN)
            assert np.allclose(reached, deviation, atol=1e-9)
            if table != "skewed":  # a tilt-rotate table on the floor reaches every direction
                assert np.all(deviation == 0.0)
                span = theta.max(axis=1) - theta.min(axis=1)
                assert np.all(span[:, 1] > 2 * np.pi)  # two laps: more than one turn
            if table == "abb_irbp_a250":  # +-720 deg: the two laps fit, and are put inside
                assert np.all(model.within_limits(theta))
    coarse, fine = np.stack(largest[:2]), np.stack(largest[2:])
    assert np.all(fine < 0.6 * coarse) and coarse.max() < 1.0


def test_faceplate_normal_singularity_is_finite_and_held() -> None:
    """(d) u along the faceplate normal (a weld on the part's top face): the rotation turns
    nothing, so it is free; it takes the middle of its range on a path that is singular
    throughout, and the neighbouring sample's value where the path passes the singular
    direction and turns back."""
    model = TABLES["abb_irbp_a250"]
    upright = Rotation.from_euler("z", [[0.0], [1.2]]).as_matrix()
    top = np.tile([0.0, 0.0, -1.0], (10, 1))
    for branch in (0, 1):
        theta, deviation = down_hand_angles(model, upright, top, DOWN, branch)
        assert np.all(np.isfinite(theta)) and np.all(deviation < 1e-12)
        assert np.allclose(theta[..., 0], 0.0, atol=1e-12)  # tilt 0: already down
        assert np.allclose(theta[..., 1], 0.5 * (model.lower[1] + model.upper[1]))
    # Tipped towards x, up to the normal and back: the singular sample in the middle.
    a = np.concatenate([np.linspace(0.4, 0.0, 9), np.linspace(0.0, 0.4, 9)[1:]])
    u = np.stack([np.sin(a), np.zeros_like(a), -np.cos(a)], axis=1)
    for branch in (0, 1):
        theta, deviation = down_hand_angles(model, upright, u, DOWN, branch)
        assert np.all(np.isfinite(theta)) and np.all(deviation < 1e-12)
        assert np.abs(np.diff(theta, axis=1)).max() < 0.06  # u steps 0.05 rad
        assert np.allclose(theta[:, 8, 1], theta[:, 7, 1])  # held through the free sample
        assert np.abs(_reached(model, upright, theta, u) - DOWN).max() < 1e-9


def test_tilt_axis_along_gravity_leaves_the_tilt_free() -> None:
    """Gravity along axis 1 (the table on its side): axis 1 turns nothing; it takes the
    middle of its range, finite, and the deviation is what axis 2 alone can do."""
    model = TABLES["abb_irbp_a250"]
    on_side = Rotation.from_euler("y", [[90.0]], degrees=True).as_matrix()  # base x along -z
    u = Rotation.random(12, random_state=4).apply([0.0, 0.0, 1.0])
    theta, deviation = down_hand_angles(model, on_side, u, DOWN, 0)
    assert np.all(np.isfinite(theta))
    assert np.allclose(theta[..., 0], 0.5 * (model.lower[0] + model.upper[0]))
    reached = _angle(_reached(model, on_side, theta, u), DOWN)
    assert np.allclose(reached, deviation, atol=1e-9)
    # v = A_1, so rho_1 = 0; axis 2 (perpendicular) keeps u at rho_2 from itself, so the
    # nearest polar angle about axis 1 is |90 deg - rho_2|.
    rho2 = _angle(u, np.array([0.0, 0.0, 1.0]))
    assert np.allclose(deviation[0], np.abs(np.pi / 2 - rho2), atol=1e-9)


def test_refuses_what_it_cannot_solve() -> None:
    model = TABLES["abb_irbp_a250"]
    u = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="branch must be 0 or 1"):
        down_hand_angles(model, np.eye(3)[None], u, DOWN, 2)
    with pytest.raises(ValueError, match=r"R_base must be \(B, 3, 3\)"):
        down_hand_angles(model, np.eye(3), u, DOWN)
    with pytest.raises(ValueError, match=r"has branch 0 only"):
        down_hand_angles(load_positioner("yaskawa_msr355"), np.eye(3)[None], u, DOWN, 1)
    parallel = SerialChain(
        np.stack([np.eye(4), np.eye(4)]), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), np.eye(4)
    )
    bad = PositionerModel(
        "par", "par", "test", parallel, -np.ones(2), np.ones(2), np.ones(2), None, ("a", "b")
    )
    with pytest.raises(ValueError, match="parallel"):
        down_hand_angles(bad, np.eye(3)[None], u, DOWN)


def test_gravity_deviation_is_the_angle_between_the_turned_axis_and_gravity() -> None:
    """The compiled deviation of given angles: arccos(g . R u) per (base, sample), on a
    strided view of faceplate poses as carry passes it, exact at the ends (0 and pi)."""
    rng = np.random.default_rng(3)
    B, S = 5, 11
    poses = np.zeros((B, S, 3, 4, 4))
    poses[..., :3, :3] = (
        Rotation.random(B * S * 3, random_state=4).as_matrix().reshape(B, S, 3, 3, 3)
    )
    plate = poses[..., -1, :, :]  # not contiguous, as in Coordination.carry
    u = rng.normal(size=(S, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    g = np.array([0.0, 0.0, -1.0])
    expected = np.arccos(np.clip(np.einsum("bsij,sj->bsi", plate[..., :3, :3], u) @ g, -1, 1))
    np.testing.assert_allclose(gravity_deviation(plate, u, g), expected, atol=1e-12)
    # R u along gravity, and against it: 0 and pi, with rounding clipped.
    up = np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    axes = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(gravity_deviation(up, axes, g), [[0.0, np.pi]])
