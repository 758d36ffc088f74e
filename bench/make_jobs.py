"""Write the benchmark jobs of ``bench/jobs/*.json``: weld seams on box parts for catalog robots.

Each job is a realistic study: a welding torch (capsule neck, TCP along tool0 z) following a
seam on a box-shaped part, the torch axis pointing into the part (tilted on some seams). The jobs
differ in robot, number of path frames (20-60), seam shape, collision checking, user constraints
and obstacles, so the bench covers the engine's paths.

Run ``python3 bench/make_jobs.py`` from the repository root to (re)write the files; the JSON files
are committed, so the bench does not depend on this script.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.transforms import matrix_to_quat_wxyz

JOBS_DIR = Path(__file__).resolve().parent / "jobs"


def torch_frame(position: np.ndarray, approach: np.ndarray, travel: np.ndarray) -> dict[str, Any]:
    """A path frame (pose in part coordinates) with tool z along ``approach``.

    Tool x is ``travel`` projected perpendicular to z, so the wrist does not wind about the torch
    axis along the seam.
    """
    z = approach / np.linalg.norm(approach)
    x = travel - np.dot(travel, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    q = matrix_to_quat_wxyz(R)
    return {
        "position": [round(float(c), 9) for c in position],
        "quat_wxyz": [round(float(c), 12) for c in q],
    }


def tilted(down: np.ndarray, toward: np.ndarray, angle_deg: float) -> np.ndarray:
    """``down`` turned by ``angle_deg`` towards the direction ``toward`` (torch lead/push angle)."""
    t = toward - np.dot(toward, down) * down
    n = np.linalg.norm(t)
    if n < 1e-12:
        return down
    a = math.radians(angle_deg)
    return math.cos(a) * down + math.sin(a) * t / n


def polyline(corners: list[list[float]], count: int, closed: bool = False) -> np.ndarray:
    """``count`` points spread evenly by arc length along the polyline through ``corners``."""
    pts = np.asarray(corners, float)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    # Corners must be path frames so the seam keeps its shape; spread the rest evenly.
    targets = np.linspace(0.0, s[-1], count, endpoint=not closed)
    out = []
    for t in targets:
        i = min(int(np.searchsorted(s, t, side="right")) - 1, len(seg) - 1)
        out.append(pts[i] + (t - s[i]) / seg[i] * (pts[i + 1] - pts[i]))
    return np.array(out)


def torch_tool(tcp_z: float, neck_radius: float = 0.02) -> dict[str, Any]:
    """A straight welding torch: TCP ``tcp_z`` along tool0 z, a capsule neck to just short of it."""
    return {
        "tcp": {"position": [0.0, 0.0, tcp_z], "quat_wxyz": [1.0, 0.0, 0.0, 0.0]},
        "shapes": [
            {
                "type": "capsule",
                "name": "torch body",
                "p0": [0.0, 0.0, 0.04],
                "p1": [0.0, 0.0, tcp_z * 0.55],
                "radius": 0.035,
            },
            {
                "type": "capsule",
                "name": "torch neck",
                "p0": [0.0, 0.0, tcp_z * 0.55],
                "p1": [0.0, 0.0, tcp_z - 0.01],
                "radius": neck_radius,
            },
        ],
        "tip_exempt_radius": 0.02,
    }


DOWN = np.array([0.0, 0.0, -1.0])


def job_kuka_straight() -> dict[str, Any]:
    """KUKA KR 6 R900: a straight 0.3 m seam on the top face, 20 frames, flat table, collision."""
    size = [0.4, 0.3, 0.15]
    top = size[2] / 2
    pts = polyline([[-0.15, 0.0, top], [0.15, 0.0, top]], 20)
    pts[-1] = [0.15, 0.0, top]
    travel = np.array([1.0, 0.0, 0.0])
    frames = [torch_frame(p, tilted(DOWN, -travel, 15.0), travel) for p in pts]
    return {
        "name": "kuka_kr6_r900 straight seam, flat table",
        "robot": {"id": "kuka_kr6_r900"},
        "tool": torch_tool(0.2),
        "part": {"name": "plate box", "box": {"size": size}},
        "path": {"frames": frames},
        "placement": {"roll": {"fixed": 0.0}, "pitch": {"fixed": 0.0}},
        "collision": {"enabled": True, "safe_distance": 0.01},
    }


def job_ur5e_l_seam() -> dict[str, Any]:
    """UR5e: an L-shaped seam on the top face, 30 frames, collision on, no user constraints."""
    size = [0.35, 0.3, 0.12]
    top = size[2] / 2
    corners = [[-0.12, -0.1, top], [0.12, -0.1, top], [0.12, 0.1, top]]
    pts = polyline(corners, 30)
    pts[-1] = corners[-1]
    frames = []
    for i, p in enumerate(pts):
        travel = pts[min(i + 1, len(pts) - 1)] - pts[max(i - 1, 0)]
        frames.append(torch_frame(p, tilted(DOWN, -travel, 20.0), np.array([1.0, 0.0, 0.0])))
    return {
        "name": "ur5e L seam (SD 5 mm: see bench/RESULTS.md)",
        "robot": {"id": "ur5e"},
        "tool": torch_tool(0.18),
        "part": {"name": "bracket box", "box": {"size": size}},
        "path": {"frames": frames},
        # 5 mm, not 10: the catalog's ur5e base/upper_arm self pair is always 6 mm apart.
        "collision": {"enabled": True, "safe_distance": 0.005},
    }


def job_abb_rectangle_cell() -> dict[str, Any]:
    """ABB IRB 2400: a rectangle around the top face, 40 frames, table and fence, bounds."""
    size = [0.6, 0.4, 0.2]
    top = size[2] / 2
    corners = [[-0.25, -0.15, top], [0.25, -0.15, top], [0.25, 0.15, top], [-0.25, 0.15, top]]
    pts = polyline(corners, 39, closed=True)
    pts = np.vstack([pts, pts[:1]])  # back to the start: a closed seam of 40 frames
    frames = []
    centre = np.array([0.0, 0.0, top])
    for p in pts:
        # Torch leans out of the rectangle by 25 deg (tip towards the inside corner of the fillet).
        frames.append(torch_frame(p, tilted(DOWN, centre - p, 25.0), np.array([1.0, 0.0, 0.0])))
    return {
        "name": "abb_irb2400 rectangle seam in a cell",
        "robot": {"id": "abb_irb2400"},
        "tool": torch_tool(0.25, 0.022),
        "part": {"name": "frame box", "box": {"size": size}},
        "path": {"frames": frames},
        "environment": {
            "boxes": [
                # Table top whose upper face is at z = -0.1 (the part rests on it when z = 0).
                {
                    "name": "table",
                    "size": [1.2, 1.0, 0.05],
                    "pose": {"position": [1.1, 0.0, -0.125], "quat_wxyz": [1, 0, 0, 0]},
                },
                {
                    "name": "fence",
                    "size": [0.05, 3.0, 2.0],
                    "pose": {"position": [2.1, 0.0, 0.5], "quat_wxyz": [1, 0, 0, 0]},
                },
            ]
        },
        "placement": {
            "x": {"min": 0.7, "max": 1.5},
            "y": {"min": -0.5, "max": 0.5},
            "z": {"fixed": 0.0},
            "roll": {"fixed": 0.0},
            "pitch": {"fixed": 0.0},
        },
        "collision": {"enabled": True, "safe_distance": 0.01},
    }


def job_ur10_circle() -> dict[str, Any]:
    """UR10: a full circle on the top face with the torch tilted 30 deg, 48 frames, no collision."""
    size = [0.5, 0.5, 0.2]
    top = size[2] / 2
    r = 0.15
    frames = []
    n = 48
    for i in range(n):
        a = 2 * math.pi * i / n
        p = np.array([r * math.cos(a), r * math.sin(a), top])
        approach = tilted(DOWN, np.array([-math.cos(a), -math.sin(a), 0.0]), 30.0)
        frames.append(torch_frame(p, approach, np.array([1.0, 0.0, 0.0])))
    return {
        "name": "ur10 circle, tilted torch, collision off",
        "robot": {"id": "ur10"},
        "tool": torch_tool(0.2),
        "part": {"name": "flange box", "box": {"size": size}},
        "path": {"frames": frames},
        "collision": {"enabled": False},
    }


def job_fanuc_arc() -> dict[str, Any]:
    """Fanuc M-10iA: a 180 deg arc, torch tilted 35 deg, 25 frames, collision, position bounds."""
    size = [0.5, 0.4, 0.25]
    top = size[2] / 2
    r = 0.15
    frames = []
    n = 25
    for i in range(n):
        a = math.pi * i / (n - 1)
        p = np.array([r * math.cos(a), r * math.sin(a) - 0.05, top])
        approach = tilted(DOWN, np.array([math.cos(a), math.sin(a), 0.0]), 35.0)
        frames.append(torch_frame(p, approach, np.array([-math.sin(a), math.cos(a), 0.0])))
    return {
        "name": "fanuc_m10ia arc, tilted torch",
        "robot": {"id": "fanuc_m10ia"},
        "tool": torch_tool(0.22),
        "part": {"name": "housing box", "box": {"size": size}},
        "path": {"frames": frames},
        "placement": {
            "x": {"min": 0.5, "max": 1.4},
            "y": {"min": -0.6, "max": 0.6},
            "z": {"min": -0.6, "max": 0.6},
        },
        "collision": {"enabled": True, "safe_distance": 0.01},
    }


def job_staubli_long() -> dict[str, Any]:
    """Staubli TX2-90: a long 0.6 m straight seam, 60 frames, collision on, flat table."""
    size = [0.8, 0.3, 0.2]
    top = size[2] / 2
    pts = polyline([[-0.3, 0.05, top], [0.3, 0.05, top]], 60)
    pts[-1] = [0.3, 0.05, top]
    travel = np.array([1.0, 0.0, 0.0])
    frames = [torch_frame(p, tilted(DOWN, np.array([0.0, 1.0, 0.0]), 20.0), travel) for p in pts]
    return {
        "name": "staubli_tx2_90 long seam, 60 frames",
        "robot": {"id": "staubli_tx2_90"},
        "tool": torch_tool(0.2),
        "part": {"name": "beam box", "box": {"size": size}},
        "path": {"frames": frames},
        "placement": {"roll": {"fixed": 0.0}, "pitch": {"fixed": 0.0}},
        "collision": {"enabled": True, "safe_distance": 0.01},
    }


JOBS = {
    "kuka_straight": job_kuka_straight,
    "ur5e_l_seam": job_ur5e_l_seam,
    "abb_rectangle_cell": job_abb_rectangle_cell,
    "ur10_circle": job_ur10_circle,
    "fanuc_arc": job_fanuc_arc,
    "staubli_long": job_staubli_long,
}


def main() -> None:
    """Write every job to ``bench/jobs/<name>.json``."""
    JOBS_DIR.mkdir(exist_ok=True)
    for name, make in JOBS.items():
        job = {"schema_version": "1", **make()}
        job.setdefault("options", {})
        job["options"].update({"seed": 0, "time_limit_s": 60.0})
        (JOBS_DIR / f"{name}.json").write_text(json.dumps(job, indent=1) + "\n")
        print(f"wrote bench/jobs/{name}.json ({len(job['path']['frames'])} frames)")


if __name__ == "__main__":
    main()
