"""URDF loading: the UR5 written as URDF text must reproduce the catalog UR5; clear errors."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from engine import solve_job
from engine.errors import InvalidJob
from engine.kinematics.numerical import NumericalIKSolver
from engine.kinematics.ur import URSolver
from engine.robots.catalog import load_robot
from engine.robots.urdf import load_urdf_robot
from engine.robots.urdf_bounds import (
    FIELD,
    MAX_JOINTS,
    MAX_LINKS,
    MAX_TREE_DEPTH,
    MAX_XML_DEPTH,
    MAX_XML_ELEMENTS,
)
from engine.transforms import matrix_to_rpy, pose_error
from schemas.job import parse_job

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(f"{v:.17g}" for v in T[:3, 3])
    rpy = " ".join(f"{v:.17g}" for v in matrix_to_rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def ur5_urdf(extra_joint: str = "", joint_type: str = "revolute", n_joints: int = 6) -> str:
    """The catalog UR5 as URDF, with a fixed mount link before joint 1 and primitive collisions."""
    m = load_robot("ur5")
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="ur5_test">',
        '<link name="base_link">',
        '<collision><geometry><cylinder radius="0.076" length="0.09"/></geometry></collision></link>',
        '<link name="mount"/>',
        '<joint name="mount_fixed" type="fixed"><parent link="base_link"/><child link="mount"/>'
        '<origin xyz="0 0 0" rpy="0 0 0"/></joint>',
    ]
    parent = "mount"
    for i in range(n_joints):
        child = f"link_{i + 1}"
        geom = {
            1: '<box size="0.1 0.12 0.4"/>',
            2: '<sphere radius="0.05"/>',
            3: '<mesh filename="package://x/link.stl"/>',
        }.get(i, '<cylinder radius="0.04" length="0.1"/>')
        parts.append(
            f'<link name="{child}"><collision><geometry>{geom}</geometry></collision></link>'
        )
        jtype = joint_type if i == 1 else "revolute"
        lim = (
            ""
            if jtype == "continuous"
            else (
                f'<limit lower="{float(m.lower[i])!r}" upper="{float(m.upper[i])!r}" effort="1" '
                f'velocity="{float(m.velocity[i])!r}"/>'
            )
        )
        parts.append(
            f'<joint name="joint_{i + 1}" type="{jtype}"><parent link="{parent}"/>'
            f'<child link="{child}"/>{_origin(m.chain.origins[i])}<axis xyz="0 0 1"/>{lim}</joint>'
        )
        parent = child
    parts.append('<link name="tool0"/>')
    parts.append(
        f'<joint name="flange" type="fixed"><parent link="{parent}"/><child link="tool0"/>'
        f"{_origin(m.chain.flange)}</joint>"
    )
    parts.append(extra_joint)
    parts.append("</robot>")
    return "\n".join(parts)


def test_urdf_ur5_forward_matches_catalog() -> None:
    robot = load_urdf_robot(ur5_urdf(), robot_id="my_ur5")
    ur5 = load_robot("ur5")
    q = np.random.default_rng(4).uniform(ur5.lower, ur5.upper, size=(200, 6))
    assert np.max(np.abs(robot.chain.forward(q) - ur5.chain.forward(q))) < 1e-12
    assert np.allclose(robot.lower, ur5.lower) and np.allclose(robot.upper, ur5.upper)
    assert np.allclose(robot.velocity, ur5.velocity)
    assert robot.id == "my_ur5" and isinstance(robot.ik, URSolver)  # a UR: its closed form
    assert "closed-form UR IK" in robot.source and "link_4/mesh" in robot.source


def test_urdf_capsules_from_primitives() -> None:
    robot = load_urdf_robot(ur5_urdf())
    base = next(c for c in robot.capsules if c.name.startswith("base_link"))
    assert base.frame == 0 and base.radius == pytest.approx(0.076)
    assert np.allclose(base.p0, [0, 0, -0.045]) and np.allclose(base.p1, [0, 0, 0.045])
    box = next(c for c in robot.capsules if c.name.startswith("link_2"))
    assert box.frame == 2 and box.radius == pytest.approx(0.5 * np.hypot(0.1, 0.12))
    assert np.linalg.norm(box.p1 - box.p0) == pytest.approx(0.4)
    sphere = next(c for c in robot.capsules if c.name.startswith("link_3"))
    assert sphere.radius == pytest.approx(0.05) and np.allclose(sphere.p0, sphere.p1)
    assert not any(c.name.startswith("link_4") for c in robot.capsules)  # mesh skipped
    for i, j in robot.self_pairs:
        assert abs(robot.capsules[i].frame - robot.capsules[j].frame) >= 2


def test_urdf_numerical_ik_solves_catalog_poses() -> None:
    robot = load_urdf_robot(ur5_urdf(), closed_form=False)
    ur5 = load_robot("ur5")
    q0 = np.array([0.2, -1.0, 1.2, -1.5, -1.4, 0.3])
    path = q0 + np.linspace(0, 0.2, 10)[:, None]
    T = ur5.chain.forward(path)
    q, residual = robot.ik.solve(T, 0, seed=q0)
    assert np.all(residual == 0.0)
    dp, dr = pose_error(ur5.chain.forward(q), T)
    assert dp.max() < 1e-10 and dr.max() < 1e-10


def test_out_of_reach_pose_stops_early_at_the_nearest_reachable_pose(monkeypatch) -> None:
    """LM on a pose 0.5 m beyond reach settles on the nearest reachable pose; it stops once
    its steps stop gaining instead of running all its iterations."""
    from engine.kinematics import numerical

    robot = load_urdf_robot(ur5_urdf(), closed_form=False)
    target = np.eye(4)
    target[:3, 3] = [1.4, 0.2, 0.5]  # the UR5 reaches about 0.85 m
    _, residual, ok, early_steps = robot.ik._solve_pose(target, robot.ik.seeds[0])
    monkeypatch.setattr(numerical, "STALL_STEPS", 10**9)
    monkeypatch.setattr(numerical, "LAMBDA_MAX", np.inf)
    _, full_residual, _, full_steps = robot.ik._solve_pose(target, robot.ik.seeds[0])
    assert not ok and residual > 0.4
    assert residual == pytest.approx(full_residual, rel=1e-3)
    assert full_steps == robot.ik.max_iterations and early_steps < full_steps / 2


def test_continuous_joint_gets_two_pi_limits() -> None:
    robot = load_urdf_robot(ur5_urdf(joint_type="continuous"))
    assert robot.lower[1] == pytest.approx(-2 * np.pi) and robot.upper[1] == pytest.approx(
        2 * np.pi
    )


def test_errors_name_the_problem() -> None:
    with pytest.raises(InvalidJob, match="not XML") as err:
        load_urdf_robot("<robot><link")
    assert err.value.field == "robot.urdf"
    with pytest.raises(InvalidJob, match=r"tip_link 'flange' not found; links are .*link_1.*tool0"):
        load_urdf_robot(ur5_urdf(), tip_link="flange")
    with pytest.raises(InvalidJob, match="6 or 7 are required"):
        load_urdf_robot(ur5_urdf(), tip_link="link_3")
    with pytest.raises(InvalidJob, match="prismatic"):
        load_urdf_robot(ur5_urdf(joint_type="prismatic"))
    with pytest.raises(InvalidJob, match="at most 100 allowed"):
        load_urdf_robot(ur5_urdf(), max_bytes=100)
    with pytest.raises(InvalidJob, match="ENTITY"):
        load_urdf_robot('<!DOCTYPE r [<!ENTITY a "b">]><robot name="x"/>')
    with pytest.raises(InvalidJob, match="no chain"):
        load_urdf_robot(ur5_urdf(), base_link="link_2", tip_link="link_1")
    with pytest.raises(InvalidJob, match="defines no <link> elements"):
        load_urdf_robot('<robot name="my_arm">...</robot>')


@pytest.mark.slow
def test_an_arm_from_urdf_solves_the_box_seam_end_to_end(recheck, monkeypatch) -> None:
    """A custom arm (the UR5 written as URDF, numerical IK) solves part of the paper's box seam;
    the answer re-checks against the catalog UR5's kinematics, which the URDF loader does not
    use. (The UR5's closed form is kept out: this is the numerical IK's job path.)"""
    from engine.kinematics.closed_form import FitResult
    from engine.robots import urdf

    monkeypatch.setattr(urdf, "fit_closed_form", lambda *args: FitResult(None, {}))
    raw = json.loads((EXAMPLES / "paper_box_seam.json").read_text())
    raw["robot"] = {"urdf": ur5_urdf()}
    raw["path"]["frames"] = raw["path"]["frames"][:9]  # the seam's first 8 segments: a short test
    job = parse_job(json.dumps(raw))
    result = solve_job(job)
    assert result.feasible and result.certificate.passed
    assert result.branch.name.startswith("seed=")
    recheck(job, result, robot_id="ur5")


def test_gradient_step_follows_the_ik_precision() -> None:
    """Closed-form IK is exact to rounding: forward differences of 1e-6. Numerical IK converges
    to 1e-10, and its noise would dominate such a step: sqrt(1e-10) = 1e-5."""
    from dataclasses import replace

    from engine.boundary import build_problem
    from engine.sumt import fd_step

    catalog = build_problem(parse_job((EXAMPLES / "paper_box_seam.json").read_text()))
    assert fd_step(catalog) == catalog.settings.tuning.fd_step == 1e-6
    custom = replace(catalog, robot=load_urdf_robot(ur5_urdf(), closed_form=False))
    assert fd_step(custom) == pytest.approx(1e-5)


def test_compiled_rotation_log_matches_rotation_vector() -> None:
    """The compiled twin of ``rotation_vector`` in the batched LM, from tiny angles to pi."""
    from engine.kinematics.numerical import _rotation_log
    from engine.transforms import axis_angle_to_matrix, rotation_vector

    rng = np.random.default_rng(3)
    axes = rng.normal(size=(400, 3))
    axes[:12] = np.eye(3)[np.arange(12) % 3]  # equal diagonal entries of (R + I) / 2 at pi
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            np.zeros(4),
            10.0 ** rng.uniform(-15, -1, 96),
            rng.uniform(0.1, 3.0, 100),
            np.pi - 10.0 ** rng.uniform(-16, -1, 190),
            np.full(10, np.pi),
        ]
    )
    R = axis_angle_to_matrix(axes, angles)
    out = np.zeros((R.shape[0], 6))
    for i in range(R.shape[0]):
        _rotation_log(np.ascontiguousarray(R[i]), out[i])
    np.testing.assert_allclose(out[:, 3:], rotation_vector(R), rtol=0.0, atol=1e-14)


def test_batched_ik_of_a_urdf_arm_solves_its_paths_and_survives_bad_poses() -> None:
    """solve_paths' compiled LM: reachable paths solved to 1e-10, poses beyond reach NaN with
    a residual, a NaN pose NaN without raising."""
    robot = load_urdf_robot(ur5_urdf(), closed_form=False)
    ur5 = load_robot("ur5")
    rng = np.random.default_rng(1)
    B, S = 6, 10
    q0 = np.array([0.2, -1.0, 1.2, -1.5, -1.4, 0.3]) + rng.uniform(-0.3, 0.3, size=(B, 1, 6))
    path = q0 + np.linspace(0.0, 0.3, S)[None, :, None]
    T = ur5.chain.forward(path)
    T[0, 5:, :3, 3] *= 3.0  # beyond reach half-way
    T[1, 3, 0, 3] = np.nan
    q, residual = robot.ik.solve_paths(T, 0)
    ok = np.isfinite(q).all(axis=-1)
    assert not ok[0, 5:].any() and np.all(residual[0, 5:] > 0.5)
    assert np.isnan(residual[1, 3]) and not ok[1, 3]
    good = np.ones((B, S), dtype=bool)
    good[0, 5:] = good[1, 3] = False
    assert ok[good].mean() > 0.9 and np.all(residual[ok] == 0.0)
    dp, dr = pose_error(ur5.chain.forward(np.where(ok[..., None], q, 0.0)), T)
    assert dp[ok].max() < 1e-10 and dr[ok].max() < 1e-10


@pytest.mark.parametrize("n_paths", [1, 2, 3, 4, 5])
def test_numerical_ik_answers_do_not_depend_on_the_batch_size(n_paths: int) -> None:
    """One LM whatever the batch size (issue 13): a path's joints and residuals are the same
    solved in a batch of any size (solve_paths), alone (solve), pose by pose from the warm
    start (solve_one), and with the chain read from the pinocchio model instead of given."""
    import pinocchio as pin

    from engine.kinematics.numerical import serial_chain

    robot = load_urdf_robot(ur5_urdf(), closed_form=False)
    ur5 = load_robot("ur5")
    rng = np.random.default_rng(4)
    q0 = np.array([0.2, -1.0, 1.2, -1.5, -1.4, 0.3]) + rng.uniform(-0.4, 0.4, size=(5, 1, 6))
    T = ur5.chain.forward(q0 + np.linspace(0.0, 0.3, 8)[None, :, None])
    T[1, 4:, :3, 3] *= 3.0  # beyond reach from the middle on: restarts from the seed
    branches = np.array([0, 3, 5, 7, 1])
    seeds = robot.ik.seeds.copy()
    q, residual = robot.ik.solve_paths(T[:n_paths], branches[:n_paths])
    for b in range(n_paths):
        q_b, residual_b = robot.ik.solve(T[b], int(branches[b]))
        np.testing.assert_array_equal(q[b], q_b)
        np.testing.assert_array_equal(residual[b], residual_b)
    start = robot.ik.seeds[branches[0]]
    for k in range(T.shape[1]):
        q_k, residual_k, ok = robot.ik.solve_one(T[0, k], start)
        assert residual_k == residual[0, k] and ok == np.isfinite(q[0, k]).all()
        if ok:
            np.testing.assert_array_equal(q_k, q[0, k])
            start = q_k
    np.testing.assert_array_equal(robot.ik.seeds, seeds)  # restarts read the seeds, never write
    read = NumericalIKSolver(robot.ik.model)
    np.testing.assert_allclose(read.chain.forward(q0[:, 0]), robot.chain.forward(q0[:, 0]))
    q_read, _ = read.solve_paths(T[:n_paths], branches[:n_paths])
    np.testing.assert_allclose(q_read, q, rtol=0.0, atol=1e-9)
    with pytest.raises(ValueError, match="not a one-axis revolute joint"):
        prismatic = pin.buildModelFromXML(ur5_urdf(joint_type="prismatic"))
        serial_chain(prismatic, prismatic.getFrameId("tool0"))


# ------------------------------------------------------------ bounds before pinocchio reads it


def tree_urdf(
    links: list[str], joints: list[tuple[str, str, str]], extra: str = "", name: str = "t"
) -> str:
    """A URDF of bare links and fixed joints given as (joint name, parent link, child link)."""
    parts = [f'<robot name="{name}">']
    parts += [f'<link name="{link}"/>' for link in links]
    parts += [
        f'<joint name="{j}" type="fixed"><parent link="{p}"/><child link="{c}"/></joint>'
        for j, p, c in joints
    ]
    return "\n".join([*parts, extra, "</robot>"])


def chain_urdf(n_joints: int) -> str:
    """Links l0 .. l<n> joined by n fixed joints, l0 the root."""
    links = [f"l{i}" for i in range(n_joints + 1)]
    return tree_urdf(links, [(f"j{i}", f"l{i}", f"l{i + 1}") for i in range(n_joints)])


def refusal(urdf: str, base_link: str = "base_link", tip_link: str = "tool0") -> str:
    """The message of the InvalidJob that load_urdf_robot raises, within a second."""
    t0 = time.perf_counter()
    with pytest.raises(InvalidJob) as err:
        load_urdf_robot(urdf, base_link, tip_link)
    assert time.perf_counter() - t0 < 1.0
    assert err.value.field == FIELD
    return err.value.message


def test_the_limits_sit_well_under_what_pinocchio_survives() -> None:
    # 3,000 chained links pass pinocchio's recursive parser; 5,000 overflow its stack.
    assert MAX_LINKS <= 1000 and MAX_JOINTS <= 1000 and MAX_TREE_DEPTH <= MAX_LINKS


def test_a_chain_of_5000_links_is_refused_quickly_before_pinocchio() -> None:
    urdf = chain_urdf(5000)
    assert len(urdf) > 400_000
    assert refusal(urdf, "l0", "l5000") == (
        f"the URDF has 5001 links; at most {MAX_LINKS} are accepted"
    )


def test_a_cycle_off_the_root_is_refused_quickly() -> None:
    """pinocchio accepts a -> b -> a beside the root; the parent walk would never end."""
    urdf = tree_urdf(["base_link", "a", "b"], [("ab", "a", "b"), ("ba", "b", "a")], name="cycle")
    message = refusal(urdf, "base_link", "a")
    assert "cycle of 2 links" in message and "must be a tree" in message


def test_the_parent_walk_ends_on_a_cycle_whatever_came_before() -> None:
    from engine.robots.urdf import _chain, _Joint

    def joint(name: str, parent: str, child: str) -> _Joint:
        return _Joint(name, "fixed", parent, child, np.eye(4), np.array([0.0, 0, 1]), 0, 0, 1)

    joints = {"b": joint("ab", "a", "b"), "a": joint("ba", "b", "a")}
    with pytest.raises(InvalidJob, match="come back to 'a', a cycle"):
        _chain(joints, "base_link", "a")


@pytest.mark.parametrize(
    ("urdf", "base", "tip", "expected"),
    [
        pytest.param(
            tree_urdf(
                ["base_link", "tool0"],
                [(f"j{i}", "base_link", "tool0") for i in range(MAX_JOINTS + 1)],
            ),
            "base_link",
            "tool0",
            f"the URDF has {MAX_JOINTS + 1} joints; at most {MAX_JOINTS} are accepted",
            id="joints",
        ),
        pytest.param(
            chain_urdf(MAX_TREE_DEPTH + 1),
            "l0",
            "l1",
            f"the kinematic tree is {MAX_TREE_DEPTH + 1} joints deep (from root 'l0' to link "
            f"'l{MAX_TREE_DEPTH + 1}'); at most {MAX_TREE_DEPTH} are accepted",
            id="tree-depth",
        ),
        pytest.param(
            tree_urdf(["base_link"], [], extra="<a>" * 100 + "</a>" * 100),
            "base_link",
            "base_link",
            f"the URDF nests elements more than {MAX_XML_DEPTH} deep (at <a>); at most "
            f"{MAX_XML_DEPTH} levels are accepted",
            id="xml-depth",
        ),
        pytest.param(
            tree_urdf(["base_link"], [], extra="<material/>" * MAX_XML_ELEMENTS),
            "base_link",
            "base_link",
            f"the URDF has more than {MAX_XML_ELEMENTS} XML elements; at most "
            f"{MAX_XML_ELEMENTS} are accepted",
            id="xml-elements",
        ),
        pytest.param(
            tree_urdf(["base_link", "a", "a"], [("j", "base_link", "a")]),
            "base_link",
            "a",
            "link name 'a' is used by 2 links; link names must be unique",
            id="duplicate-link",
        ),
        pytest.param(
            tree_urdf(["base_link", "a", "b"], [("j", "base_link", "a"), ("j", "a", "b")]),
            "base_link",
            "b",
            "joint name 'j' is used by 2 joints; joint names must be unique",
            id="duplicate-joint",
        ),
        pytest.param(
            tree_urdf(["base_link", ""], []),
            "base_link",
            "base_link",
            "<link> number 2 has no name attribute; every link needs a name",
            id="unnamed-link",
        ),
        pytest.param(
            tree_urdf(["base_link", "a"], [("j", "base_link", "ghost")]),
            "base_link",
            "a",
            "joint 'j' has child link 'ghost', which is not defined; the URDF defines 2 links: "
            "'a', 'base_link'",
            id="missing-child",
        ),
        pytest.param(
            tree_urdf(["base_link", "a"], [("j", "nowhere", "a")]),
            "base_link",
            "a",
            "joint 'j' has parent link 'nowhere', which is not defined; the URDF defines 2 "
            "links: 'a', 'base_link'",
            id="missing-parent",
        ),
        pytest.param(
            '<robot name="r"><link name="base_link"/><link name="a"/>'
            '<joint name="j" type="fixed"><child link="a"/></joint></robot>',
            "base_link",
            "a",
            "joint 'j' lacks <parent link=...>",
            id="no-parent-element",
        ),
        pytest.param(
            tree_urdf(
                ["base_link", "a", "b"],
                [("ja", "base_link", "a"), ("jb", "base_link", "b"), ("again", "a", "b")],
            ),
            "base_link",
            "b",
            "link 'b' is the child of two joints, 'jb' and 'again'; in a URDF (a tree) each link "
            "has at most one parent joint",
            id="second-parent",
        ),
        pytest.param(
            tree_urdf(["base_link", "a"], [("loop", "a", "a")]),
            "base_link",
            "a",
            "the joints form a cycle of 1 link ('a' -> 'a', child to parent); a URDF must be "
            "a tree",
            id="self-loop",
        ),
        pytest.param(
            tree_urdf(["base_link", "a", "island"], [("j", "base_link", "a")]),
            "base_link",
            "a",
            "the URDF has 2 root links (links without a parent joint: 'base_link', 'island'); "
            "a URDF is one tree with exactly one root",
            id="two-roots",
        ),
        pytest.param(
            tree_urdf(
                ["base_link", "a", "b"], [("ja", "base_link", "a"), ("jb", "base_link", "b")]
            ),
            "a",
            "b",
            "no chain from 'a' to 'b': walking from 'b' to its parents ends at 'base_link' "
            "without passing 'a'; tip_link must be reachable from base_link along parent -> "
            "child joints",
            id="tip-not-below-base",
        ),
    ],
)
def test_each_bound_is_refused_with_what_is_wrong_and_the_limit(
    urdf: str, base: str, tip: str, expected: str
) -> None:
    assert refusal(urdf, base, tip) == expected


def test_a_long_list_of_links_is_shortened_in_messages() -> None:
    urdf = chain_urdf(60)
    message = refusal(urdf, "l0", "tool0")
    assert message.startswith("tip_link 'tool0' not found; links are 'l0', 'l1', 'l10'")
    assert message.endswith("and 41 more")


def test_a_urdf_within_the_bounds_still_loads() -> None:
    """A UR5 with 200 extra fixed frames hanging off its base and a 40-link sensor chain."""
    extra = "\n".join(
        f'<link name="frame{i}"/><joint name="jf{i}" type="fixed"><parent link="base_link"/>'
        f'<child link="frame{i}"/></joint>'
        for i in range(200)
    )
    extra += "\n".join(
        f'<link name="s{i + 1}"/><joint name="js{i}" type="fixed">'
        f'<parent link="{"tool0" if i == 0 else f"s{i}"}"/><child link="s{i + 1}"/></joint>'
        for i in range(40)
    )
    robot = load_urdf_robot(ur5_urdf(extra_joint=extra))
    assert robot.n_joints == 6
