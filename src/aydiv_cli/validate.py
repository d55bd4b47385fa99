"""Checks of values, not only of presence: what a converted frame must satisfy.

`check_frame` runs on every frame a source yields before it reaches the cache. A frame
fails (ValueProblem naming the field) when its pose or a camera extrinsic is not a rigid
transform, an intrinsic matrix is not finite and invertible, a distortion is not finite, a
box has a non-finite value or a size that is not positive, or a LiDAR point lies farther
than `max_point_range` metres from the ego origin (a damaged page decodes to 1e38 m, a real
sensor sees 300 m at most). Non-finite points are different: sensors emit them for missing
returns, so they are dropped and counted rather than failing the frame. A frame with no
boxes is a valid frame.

Tolerances: a rotation passes when `|R^T R - I| <= 1e-3` and `det R` is within 1e-3 of 1,
loose enough for transforms stored as float32 or printed with 6 digits (KITTI's are within
1e-7), tight enough that a non-normalised quaternion or a scaled matrix fails.
"""

from __future__ import annotations

import numpy as np

from aydiv_cli.frames import BOX_PARAMS, Frame

DEFAULT_MAX_POINT_RANGE = 1000.0  # metres from the ego origin
RIGID_TOL = 1e-3
MIN_ABS_DET = 1e-12


class ValueProblem(ValueError):
    """A value that cannot be right; the message starts with the field's name."""


def finite(values: np.ndarray, field: str) -> None:
    values = np.asarray(values, dtype=np.float64)
    if not np.isfinite(values).all():
        bad = values.reshape(-1)[~np.isfinite(values.reshape(-1))][0]
        raise ValueProblem(f"{field}: non-finite value ({bad})")


def invertible(M: np.ndarray, field: str) -> None:
    finite(M, field)
    det = float(np.linalg.det(np.asarray(M, dtype=np.float64)))
    if abs(det) < MIN_ABS_DET:
        raise ValueProblem(f"{field}: singular matrix (determinant {det:.3g})")


def rigid(T: np.ndarray, field: str) -> None:
    """A 4x4 (or 3x4) transform whose rotation is orthonormal with determinant +1."""
    T = np.asarray(T, dtype=np.float64)
    finite(T, field)
    if T.shape == (4, 4) and not np.allclose(T[3], (0, 0, 0, 1), atol=RIGID_TOL):
        raise ValueProblem(f"{field}: last row {T[3].tolist()} is not (0, 0, 0, 1)")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if err > RIGID_TOL or abs(det - 1) > RIGID_TOL:
        raise ValueProblem(
            f"{field}: not a rigid transform (rotation off orthonormal by {err:.3g}, "
            f"determinant {det:.4g})"
        )


def check_boxes(params: np.ndarray, field: str = "boxes") -> None:
    params = np.asarray(params, dtype=np.float64).reshape(-1, 7)
    if not len(params):
        return
    bad = ~np.isfinite(params)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueProblem(f"{field}[{row}].{BOX_PARAMS[col]}: non-finite value")
    sizes = params[:, 3:6]
    if (sizes <= 0).any():
        row, col = np.argwhere(sizes <= 0)[0]
        raise ValueProblem(
            f"{field}[{row}].{BOX_PARAMS[3 + col]}: size {sizes[row, col]} is not positive"
        )


def check_frame(frame: Frame, max_point_range: float = DEFAULT_MAX_POINT_RANGE) -> int:
    """Validate `frame` in place: drop non-finite points (returns how many), raise otherwise."""
    rigid(frame.T_world_from_ego, "T_world_from_ego")
    for cam in frame.cameras:
        invertible(cam.K, f"camera {cam.name} K")
        finite(cam.dist, f"camera {cam.name} dist")
        rigid(cam.T_cam_from_ego, f"camera {cam.name} T_cam_from_ego")
    keep = np.isfinite(frame.points).all(axis=1)
    dropped = int((~keep).sum())
    if dropped:
        frame.points = frame.points[keep]
    if len(frame.points):
        dist = np.linalg.norm(frame.points[:, :3].astype(np.float64), axis=1)
        far = int(dist.argmax())
        if dist[far] > max_point_range:
            raise ValueProblem(
                f"points: point {far} lies {dist[far]:.3g} m from the sensor, beyond the "
                f"{max_point_range:g} m bound (--max-point-range)"
            )
    check_boxes(frame.boxes.params)
    return dropped
