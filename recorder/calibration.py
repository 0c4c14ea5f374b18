"""Loading a camera calibration for ``rovlog record --calibration FILE``.

Accepted formats:

- JSON: ``{"width": 640, "height": 480, "K": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "D": [k1, k2, p1, p2, k3]}``
  (``fx``/``fy``/``cx``/``cy`` keys instead of ``K`` also work; ``D`` is optional);
- OpenCV ``FileStorage`` YAML or XML as written by OpenCV's calibration tools: ``camera_matrix``,
  ``distortion_coefficients``, ``image_width``, ``image_height``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hwlink.camera_model import CameraIntrinsics
from recorder.errors import BadCalibration


def _from_mapping(path: Path, d: dict[str, Any]) -> CameraIntrinsics:
    try:
        width, height = int(d["width"]), int(d["height"])
        if "K" in d:
            k = [float(x) for x in d["K"]]
            if len(k) != 9:
                raise BadCalibration(path, f"K has {len(k)} elements, expected 9")
            fx, cx, fy, cy = k[0], k[2], k[4], k[5]
        else:
            fx, fy, cx, cy = (float(d[n]) for n in ("fx", "fy", "cx", "cy"))
        dist = tuple(float(x) for x in d.get("D", (0.0,) * 5))
    except KeyError as exc:
        raise BadCalibration(path, f"missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise BadCalibration(path, f"bad value: {exc}") from None
    return _checked(path, CameraIntrinsics(width, height, fx, fy, cx, cy, dist))


def _checked(path: Path, cam: CameraIntrinsics) -> CameraIntrinsics:
    values = (cam.fx, cam.fy, cam.cx, cam.cy, *cam.distortion)
    if cam.width <= 0 or cam.height <= 0:
        raise BadCalibration(path, f"image size {cam.width}×{cam.height} is not positive")
    if not all(math.isfinite(v) for v in values) or cam.fx <= 0 or cam.fy <= 0:
        raise BadCalibration(path, "focal lengths must be positive and all values finite")
    return cam


def _from_filestorage(path: Path) -> CameraIntrinsics:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise BadCalibration(path, "neither JSON nor an OpenCV FileStorage file")
        k = fs.getNode("camera_matrix").mat()
        d = fs.getNode("distortion_coefficients").mat()
        w = fs.getNode("image_width").real()
        h = fs.getNode("image_height").real()
    finally:
        fs.release()
    if k is None or k.shape != (3, 3):
        raise BadCalibration(path, "camera_matrix missing or not 3×3")
    dist = tuple(float(x) for x in np.asarray(d).ravel()) if d is not None else (0.0,) * 5
    cam = CameraIntrinsics(int(w), int(h), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), dist)
    return _checked(path, cam)


def load_calibration(path: Path | str) -> CameraIntrinsics:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise BadCalibration(path, exc.strerror or str(exc)) from None
    except UnicodeDecodeError:
        raise BadCalibration(path, "not a text file") from None
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BadCalibration(path, f"bad JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
        if not isinstance(data, dict):
            raise BadCalibration(path, "expected a JSON object")
        return _from_mapping(path, data)
    try:
        return _from_filestorage(path)
    except cv2.error as exc:
        raise BadCalibration(path, f"OpenCV could not parse it: {exc.err}") from None
