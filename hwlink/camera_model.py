"""Pinhole camera model of the PRO-class 640×480 camera (OpenCV convention: x right, y down, z forward)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Intrinsics in pixels. ``distortion`` is OpenCV's plumb-bob (k1, k2, p1, p2, k3)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))
    frame_id: str = "camera"

    def matrix(self) -> np.ndarray:
        """The 3×3 camera matrix K (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project N×3 camera-frame points (metres, z forward) to N×2 pixel coordinates (no distortion)."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        u = self.fx * p[:, 0] / z + self.cx
        v = self.fy * p[:, 1] / z + self.cy
        return np.stack([u, v], axis=1)


# The nominal calibration of the PRO-class camera: 640×480, about 60° horizontal field of view in water.
# The simulator's camera matches it exactly; a real camera should be calibrated (--calibration FILE).
NOMINAL_PRO_CAMERA = CameraIntrinsics(width=640, height=480, fx=554.0, fy=554.0, cx=319.5, cy=239.5)
