"""The iCub in the view: the icub-models URDF's visual meshes placed by pinocchio.

pinocchio (already the project's kinematics) parses the URDF and its visual geometry (mesh file,
scale, placement on its link); trimesh (a viser dependency) loads the STL meshes the package
ships; viser shows each mesh once and is then sent only the new pose of every mesh below a
moving arm joint. Measured (``./run bench view``): viser's own ``ViserUrdf.update_cfg``
(yourdfpy scene graph) ran at 6 updates/s for the 32-joint iCub, this path (one
``forwardKinematics`` plus a pose message per arm mesh) at 73 to 124 updates/s, above the
view's 20 Hz.

Frames: everything is drawn in the URDF root frame ``root_link`` (the frame of the hand poses
and the policy), m; joints not given (legs, torso, head) stay at 0 rad.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.robot.kinematics import DEFAULT_ROBOT, quat_wxyz_from_rotation
from tpc_hw.robot.limits import arm_joint_names


@dataclass
class _Part:
    name: str
    joint: int  # pinocchio parent joint id
    placement: Any  # pin.SE3 mesh placement in its joint frame
    handle: Any = None
    moves: bool = False


MESH_CELL_M = 0.006
"""Meshes are simplified by merging vertices closer than this (m), for display only: the
iCub's 273 k triangles become 81 k, less to send to and draw in a browser (software WebGL in
headless Chromium redraws slowly)."""


def simplify(vertices: np.ndarray, faces: np.ndarray, cell_m: float = MESH_CELL_M
             ) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: one vertex (the mean) per ``cell_m`` cube, degenerate faces dropped.

    Written here because trimesh's decimation needs an extra compiled package; a display-only
    simplification needs no more than this."""
    v = np.asarray(vertices, dtype=float)
    cells = np.floor(v / cell_m).astype(np.int64)
    _, inv, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    merged = np.zeros((counts.size, 3))
    np.add.at(merged, inv, v)
    merged /= counts[:, None]
    f = inv[np.asarray(faces, dtype=np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return merged, f[keep]


def _share_dir(urdf: Path) -> Path:
    """The folder that holds ``iCub/`` (package://iCub/... resolves below it)."""
    return urdf.parent.parent.parent.parent


class RobotScene:
    """Adds the robot's meshes to a viser scene under ``root``; :meth:`set_arm` moves an arm."""

    def __init__(self, scene: Any, *, robot: str = DEFAULT_ROBOT, root: str = "/icub",
                 stop: Any = None) -> None:
        """``stop``: an Event; when set, loading ends after the current mesh."""
        import icub_models
        import pinocchio as pin
        import trimesh

        self._pin = pin
        urdf = Path(icub_models.get_model_file(robot))
        self.model = pin.buildModelFromUrdf(str(urdf))
        geom = pin.buildGeomFromUrdf(
            self.model, str(urdf), pin.GeometryType.VISUAL, package_dirs=[str(_share_dir(urdf))]
        )
        self.data = self.model.createData()
        self.q = pin.neutral(self.model)
        self._idx: dict[str, int] = {}
        for side in ("right", "left"):
            for jn in arm_joint_names(side):
                jid = self.model.getJointId(jn)
                self._idx[jn] = int(self.model.idx_qs[jid])
        arm_joints = {self.model.getJointId(j) for j in self._idx}
        self.parts: list[_Part] = []
        self.n_faces = 0
        pin.forwardKinematics(self.model, self.data, self.q)
        for obj in geom.geometryObjects:
            if stop is not None and stop.is_set():
                break
            path = getattr(obj, "meshPath", "")
            if not path or not Path(path).is_file():
                continue
            mesh = trimesh.load(path, force="mesh")
            mesh.apply_scale(np.asarray(obj.meshScale, dtype=float))
            part = _Part(obj.name, int(obj.parentJoint), obj.placement)
            j = part.joint
            while j > 0:  # moves if an arm joint is on its chain to the root
                if j in arm_joints:
                    part.moves = True
                    break
                j = self.model.parents[j]
            rgba = np.asarray(obj.meshColor, dtype=float)
            color = (0.85, 0.62, 0.35) if part.moves else tuple(float(c) for c in rgba[:3] * 0.85)
            wxyz, pos = self._pose(part)
            verts, faces = simplify(mesh.vertices, mesh.faces)
            self.n_faces += len(faces)
            part.handle = scene.add_mesh_simple(
                f"{root}/{obj.name}",
                verts.astype(np.float32),
                faces.astype(np.uint32),
                color=color,
                wxyz=wxyz,
                position=pos,
            )
            self.parts.append(part)

    def _pose(self, part: _Part) -> tuple[np.ndarray, np.ndarray]:
        M = self.data.oMi[part.joint] * part.placement
        return quat_wxyz_from_rotation(M.rotation), np.asarray(M.translation, dtype=float)

    def set_arm(self, side: str, q: np.ndarray) -> None:
        """Arm joints of ``side`` (7,) rad (``arm_joint_names`` order)."""
        for jn, v in zip(arm_joint_names(side), np.asarray(q, dtype=float), strict=True):
            self.q[self._idx[jn]] = v

    def remove(self) -> None:
        """Take every mesh out of the scene."""
        for part in self.parts:
            part.handle.remove()
        self.parts = []

    def push(self) -> None:
        """Send the new pose of every moving mesh."""
        self._pin.forwardKinematics(self.model, self.data, self.q)
        for part in self.parts:
            if part.moves:
                wxyz, pos = self._pose(part)
                part.handle.wxyz = wxyz
                part.handle.position = pos

    def link_position(self, frame: str) -> np.ndarray:
        """Position (3,) m, root frame, of a URDF frame at the current joints."""
        self._pin.framesForwardKinematics(self.model, self.data, self.q)
        return np.asarray(self.data.oMf[self.model.getFrameId(frame)].translation, dtype=float)
