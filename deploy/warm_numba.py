"""Fill numba's on-disk cache at image build time (deploy/Dockerfile runs this once).

The engine's kernels (engine/compiled.py) are compiled on first use and cached in
``NUMBA_CACHE_DIR``; an image that ships the cache spares every new container the compile (about
2 s at its first solve, 4 s more for a robot from URDF). This script runs ``cellplace solve``, the
path of a worker's solve plus the replay page and every robot program, on jobs that together
reach every kernel family: an OPW arm (the paper's box seam, KUKA), a UR arm (the same seam on a
UR5e), a positioner job with down-hand (ABB), and two robots from URDF: the catalog UR5 written
as URDF (recognised: the UR closed form fitted to its joint frames) and the same arm with its
wrist bent off the UR structure by 2 cm (not recognised: the numerical IK). ``NUMBA_CPU_NAME=generic`` (set by the Dockerfile) makes the cached code
load on any x86-64 CPU, not only the build machine's.

Run with ``python -I`` so that ``engine`` is the installed package, not a source tree beside the
script: numba keys its cache by the path of the kernel's source file.

    python -I deploy/warm_numba.py EXAMPLES_DIR
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from engine.robots.catalog import load_robot
from engine.transforms import matrix_to_rpy
from service.cli import EXIT_FEASIBLE, EXIT_INFEASIBLE, main


def _origin(T: Any) -> str:
    xyz = " ".join(f"{v:.17g}" for v in T[:3, 3])
    rpy = " ".join(f"{v:.17g}" for v in matrix_to_rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def catalog_as_urdf(robot_id: str, wrist_offset_m: float = 0.0) -> str:
    """A catalog arm written as URDF (its chain, limits and a capsule per link), so that the
    engine loads it as a URDF robot. ``wrist_offset_m`` moves the fifth joint that far along its
    frame's x axis: the arm then matches neither the UR nor the OPW structure and is solved with
    the numerical IK (``engine.kinematics.closed_form`` recognises the unmodified one)."""
    m = load_robot(robot_id)
    parts = ['<?xml version="1.0"?>', f'<robot name="{robot_id}_urdf">', '<link name="base_link"/>']
    parent = "base_link"
    for i in range(len(m.lower)):
        child = f"link_{i + 1}"
        origin = m.chain.origins[i].copy()
        if i == 4:
            origin[:3, 3] += wrist_offset_m * origin[:3, 0]
        parts.append(
            f'<link name="{child}"><collision><geometry><cylinder radius="0.04" length="0.1"/>'
            "</geometry></collision></link>"
        )
        parts.append(
            f'<joint name="joint_{i + 1}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/>{_origin(origin)}<axis xyz="0 0 1"/>'
            f'<limit lower="{float(m.lower[i])!r}" upper="{float(m.upper[i])!r}" effort="1" '
            f'velocity="{float(m.velocity[i])!r}"/></joint>'
        )
        parent = child
    parts.append('<link name="tool0"/>')
    parts.append(
        f'<joint name="flange" type="fixed"><parent link="{parent}"/><child link="tool0"/>'
        f"{_origin(m.chain.flange)}</joint>"
    )
    parts.append("</robot>")
    return "\n".join(parts)


def warm_jobs(examples: Path) -> dict[str, dict[str, Any]]:
    """The jobs to solve, by name."""
    box = json.loads((examples / "paper_box_seam.json").read_text())
    ur = json.loads(json.dumps(box))
    ur["robot"] = {"id": "ur5e"}
    urdf = json.loads(json.dumps(box))
    urdf["robot"] = {"urdf": catalog_as_urdf("ur5"), "base_link": "base_link", "tip_link": "tool0"}
    numerical = json.loads(json.dumps(box))
    numerical["robot"] = {
        "urdf": catalog_as_urdf("ur5", wrist_offset_m=0.02),
        "base_link": "base_link",
        "tip_link": "tool0",
    }
    positioner = json.loads((examples / "positioner_spiral_seam_floor.json").read_text())
    return {
        "opw": box,
        "ur": ur,
        "urdf": urdf,
        "urdf-numerical": numerical,
        "positioner": positioner,
    }


def run(examples: Path) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        for name, job in warm_jobs(examples).items():
            path = Path(tmp) / f"{name}.json"
            path.write_text(json.dumps(job))
            t0 = time.monotonic()
            code = main(["solve", str(path), "--out", str(Path(tmp) / name), "--quiet"])
            print(f"warm_numba: {name}: exit {code} in {time.monotonic() - t0:.1f} s", flush=True)
            if code not in (EXIT_FEASIBLE, EXIT_INFEASIBLE):
                return code
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: python -I deploy/warm_numba.py EXAMPLES_DIR", file=sys.stderr)
        sys.exit(2)
    sys.exit(run(Path(sys.argv[1])))
