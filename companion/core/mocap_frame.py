"""A motion-capture system's frame to the mission's world frame (ENU), vectorised over bodies.

Motion-capture systems disagree on axes: Vicon and Qualisys stream Z-up, OptiTrack's Motive
streams Y-up by default (X, Y up, Z toward the viewer: right-handed), some setups are NED.
Their origins and their x axes are wherever the lab's calibration wand put them. The mission
is written in its own ENU frame (x east / along the room, y north, z up; yaw CCW from +x).

The map, applied in this order (units: metres, radians):

    p_world = Rz(yaw_offset) (A p_system - origin)

``A`` is the axis change of :data:`AXES` (a proper rotation for each convention), ``origin``
the mission's origin as the mocap measures it after the axis change, ``yaw_offset`` the turn
from the mocap's x axis to the mission's. The vehicle's heading is the direction of the rigid
body's x axis (its nose: define the body in the mocap software with +x along the nose), mapped
the same way and projected on the horizontal plane; roll and pitch are not needed by the law.

Quaternions are (w, x, y, z), the order libmotioncapture and the mocap SDKs use.

Run ``python -m companion.core.mocap_frame`` for a demo: an OptiTrack pose to ENU and back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: system axes -> ENU axes, v_enu = A @ v_system.
AXES: dict[str, np.ndarray] = {
    "z_up": np.eye(3),
    # Y-up (Motive's default): ENU = (x, -z, y), +90 degrees about x.
    "y_up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    # NED world, FRD bodies: ENU = (y, x, -z).
    "ned": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
}

#: which body axis points up for a level vehicle, and its sign (the body's own convention).
_BODY_UP: dict[str, tuple[int, float]] = {"z_up": (2, 1.0), "y_up": (1, 1.0), "ned": (2, -1.0)}


@dataclass(frozen=True)
class FrameMap:
    """How one mocap installation's frame sits in the mission's ENU frame."""

    axes: str = "z_up"  # a key of AXES
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the mission origin, mocap frame after A
    yaw_offset_rad: float = 0.0  # mission x axis = mocap x axis turned by this, CCW

    def __post_init__(self) -> None:
        if self.axes not in AXES:
            raise ValueError(f"axes: unknown convention {self.axes!r} (choose from {', '.join(AXES)})")


def _rz(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3) rotation matrices (body -> system)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) quaternions (w, x, y, z), w >= 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r, axis1=-2, axis2=-1)
    cand = np.stack([tr, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], -1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    for i in range(4):  # each branch where it is the best-conditioned
        m = k == i
        if not np.any(m):
            continue
        rm = r[m]
        if i == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack([s / 4, (rm[:, 2, 1] - rm[:, 1, 2]) / s, (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                             (rm[:, 1, 0] - rm[:, 0, 1]) / s], -1)  # fmt: skip
        else:
            a, b, c = i - 1, i % 3, (i + 1) % 3
            s = 2.0 * np.sqrt(1.0 + rm[:, a, a] - rm[:, b, b] - rm[:, c, c])
            out = np.empty((len(rm), 4))
            out[:, 0] = (rm[:, c, b] - rm[:, b, c]) / s
            out[:, 1 + a] = s / 4
            out[:, 1 + b] = (rm[:, b, a] + rm[:, a, b]) / s
            out[:, 1 + c] = (rm[:, c, a] + rm[:, a, c]) / s
            q[m] = out
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def to_world(fm: FrameMap, pos_system_m: np.ndarray, q_system_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mocap positions (N, 3) and orientations (N, 4) -> ENU positions (N, 3) and yaw (N,) [rad]."""
    a = AXES[fm.axes]
    rw = _rz(fm.yaw_offset_rad)
    p = (np.asarray(pos_system_m, dtype=float) @ a.T - np.asarray(fm.origin_m)) @ rw.T
    nose_system = quat_to_matrix(q_system_wxyz)[..., :, 0]  # the body's x axis in the mocap frame
    nose = nose_system @ a.T @ rw.T
    return p, np.arctan2(nose[..., 1], nose[..., 0])


def to_system(fm: FrameMap, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse for a level vehicle: ENU (N, 3) and yaw (N,) -> mocap positions and quaternions.

    What a simulated mocap streams, so that simulation exercises the same :func:`to_world`.
    """
    a = AXES[fm.axes]
    rw = _rz(fm.yaw_offset_rad)
    p = (np.asarray(pos_enu_m, dtype=float) @ rw + np.asarray(fm.origin_m)) @ a
    yaw = np.asarray(yaw_enu_rad, dtype=float) - fm.yaw_offset_rad
    nose = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1) @ a  # in the mocap frame
    up = np.broadcast_to(a.T @ np.array([0.0, 0.0, 1.0]), nose.shape)
    axis, sign = _BODY_UP[fm.axes]
    cols = [None, None, None]
    cols[0], cols[axis] = nose, sign * up
    third = 3 - axis  # the remaining body axis (1 or 2): completes a right-handed frame
    cols[third] = np.cross(cols[(third + 1) % 3], cols[(third + 2) % 3])
    return p, matrix_to_quat(np.stack(cols, -1))


if __name__ == "__main__":
    fm = FrameMap("y_up", origin_m=(1.0, 2.0, 0.0), yaw_offset_rad=np.pi / 2)
    p_sys, q_sys = to_system(fm, np.array([[3.0, 1.0, 1.0]]), np.array([0.3]))
    print("OptiTrack (Y-up) sees", p_sys.round(3), "quaternion wxyz", q_sys.round(3))
    p, yaw = to_world(fm, p_sys, q_sys)
    print("mission ENU", p.round(3), "yaw", yaw.round(3), "rad")
