"""Stereo pairs and depth images → 3D points (step 1 of the method).

A rectified pair is matched with OpenCV's semi-global block matcher (StereoSGBM); its parameters
follow from the image size and the depth range of interest (:func:`matcher_parameters`), each
overridable. An unrectified pair (full calibration K1, D1, K2, D2, R, T) is rectified with
OpenCV first. Disparities come back with 1/16-pixel resolution; invalid and out-of-range ones
are dropped; the left–right consistency check is SGBM's ``disp12MaxDiff`` (a pixel whose
disparity disagrees with the right view's by more than that many pixels is invalid).

Points are ``(N, 3)`` in the left (rectified) camera frame — x right, y down, z forward — or in
the world frame when a camera-to-world transform is given; each point keeps the index of its
pixel, so segmentation results map back onto the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boxgrasp.errors import InputError

#: Default depth range of interest (m): a table-top seen from an arm's camera.
NEAR, FAR = 0.2, 2.0


#: Disparity noise (pixels, one sigma) assumed for the per-point depth uncertainty.
DISPARITY_SIGMA = 0.25


@dataclass(frozen=True)
class Cloud:
    """Points ``(N, 3)``, the flat pixel index ``(N,)`` each came from (of an image ``shape``,
    height × width) and each point's depth along the optical axis ``(N,)``."""

    points: np.ndarray
    pixels: np.ndarray
    shape: tuple[int, int]
    depth: np.ndarray

    def depth_sigma(self, fx: float, baseline: float,
                    disparity_sigma: float = DISPARITY_SIGMA) -> np.ndarray:
        """Stereo depth uncertainty per point: ``z² · σ_d / (fx · B)`` (m)."""
        return self.depth**2 * np.float32(disparity_sigma / (fx * baseline))


#: The most disparities the matcher may search (SGBM's cost volume grows with them: 256 at
#: VGA is about 160 MB).
MAX_DISPARITIES = 256
#: The StereoSGBM parameters a request may override: (type, least, most).
SGBM_PARAMETERS = {
    "minDisparity": (int, -MAX_DISPARITIES, 4 * MAX_DISPARITIES),
    "numDisparities": (int, 16, MAX_DISPARITIES),
    "blockSize": (int, 1, 31),
    "P1": (int, 0, 1 << 24),
    "P2": (int, 0, 1 << 24),
    "disp12MaxDiff": (int, -1, 1024),
    "uniquenessRatio": (int, 0, 100),
    "speckleWindowSize": (int, 0, 1000),
    "speckleRange": (int, 0, 64),
    "preFilterCap": (int, 1, 255),
}


def matcher_parameters(width: int, fx: float, baseline: float, channels: int = 1, *,
                       near: float = NEAR, far: float = FAR, block_size: int | None = None,
                       **overrides) -> dict:
    """StereoSGBM parameters for images ``width`` wide, from the depth range ``[near, far]``:
    the disparity search spans ``fx·B/far … fx·B/near`` (``numDisparities`` a multiple of 16,
    at most :data:`MAX_DISPARITIES`), the block size grows with the image, ``P1 = 8·c·b²`` and
    ``P2 = 32·c·b²`` as OpenCV recommends, uniqueness 10 %, speckle filtering, and a 1-pixel
    left–right check. ``overrides`` are checked against :data:`SGBM_PARAMETERS` (type and
    range) before the matcher allocates anything."""
    if not 0 < near < far:
        raise InputError(f"the depth range must have 0 < near < far, got {near}, {far}",
                         field="stereo.near", code="out_of_range")
    block = block_size or (5 if width <= 800 else 7)
    if block < 1 or block % 2 == 0:
        raise InputError(f"block_size must be odd and >= 1, got {block}",
                         field="stereo.block_size", code="out_of_range")
    low = int(np.floor(fx * baseline / far))
    high = int(np.ceil(fx * baseline / near))
    count = max(16, int(np.ceil((high - low) / 16)) * 16)
    if count > MAX_DISPARITIES and "numDisparities" not in overrides:
        least = fx * baseline / (low + MAX_DISPARITIES)
        raise InputError(f"stereo.near {near:g} m asks for {count} disparities with this "
                         f"calibration (fx·B = {fx * baseline:.1f} px·m); at most "
                         f"{MAX_DISPARITIES}: near {least:.3f} m or farther", field="stereo.near",
                         code="out_of_range")
    parameters = {
        "minDisparity": low, "numDisparities": count, "blockSize": block,
        "P1": 8 * channels * block**2, "P2": 32 * channels * block**2,
        "disp12MaxDiff": 1, "uniquenessRatio": 10, "speckleWindowSize": 100,
        "speckleRange": 2, "preFilterCap": 63,
    }
    unknown = set(overrides) - set(parameters)
    if unknown:
        raise InputError(f"unknown stereo parameters {sorted(unknown)}; known: "
                         f"{sorted(parameters)}", field="stereo", code="unknown_value")
    for name, value in overrides.items():
        kind, least, most = SGBM_PARAMETERS[name]
        if isinstance(value, bool) or not isinstance(value, int) or not least <= value <= most:
            raise InputError(f"stereo.{name} must be an integer from {least} to {most}, got "
                             f"{str(value)[:40]!r}", field=f"stereo.{name}",
                             code="out_of_range")
    parameters.update(overrides)
    if parameters["numDisparities"] % 16:
        raise InputError(f"stereo.numDisparities must be a multiple of 16, got "
                         f"{parameters['numDisparities']}", field="stereo.numDisparities",
                         code="out_of_range")
    if parameters["blockSize"] % 2 == 0:
        raise InputError(f"stereo.blockSize must be odd, got {parameters['blockSize']}",
                         field="stereo.blockSize", code="out_of_range")
    if parameters["P2"] <= parameters["P1"]:
        raise InputError(f"stereo.P2 ({parameters['P2']}) must exceed stereo.P1 "
                         f"({parameters['P1']})", field="stereo.P2", code="out_of_range")
    return parameters


def _grey(image: np.ndarray) -> np.ndarray:
    import cv2

    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY if image.shape[2] == 3 else
                            cv2.COLOR_RGBA2GRAY)
    if image.dtype != np.uint8:
        return cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


def disparity(left: np.ndarray, right: np.ndarray, parameters: dict) -> np.ndarray:
    """Disparity ``(H, W)`` float32 in pixels of a rectified pair; NaN where invalid."""
    import cv2

    if left.shape[:2] != right.shape[:2]:
        raise InputError(f"the left image is {left.shape[1]}x{left.shape[0]} and the right "
                         f"{right.shape[1]}x{right.shape[0]}; they must match",
                         field="right", code="size_mismatch")
    matcher = cv2.StereoSGBM_create(mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY, **parameters)
    raw = matcher.compute(_grey(left), _grey(right))  # int16, 1/16 px
    valid = raw > (parameters["minDisparity"] - 1) * 16
    return np.where(valid, raw.astype(np.float32) / 16.0, np.nan)


def trim_edges(disp: np.ndarray, radius: int = 2, jump: float = 1.0) -> np.ndarray:
    """``disp`` with NaN wherever the valid disparities within ``radius`` pixels span more than
    ``jump`` pixels: the band along depth edges where block matching smears the nearer
    surface over the farther one (by about half a block), which would make an object's boxes
    a few millimetres too wide on every side it is seen against the table."""
    if radius <= 0:
        return disp
    import cv2

    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    invalid = np.isnan(disp)
    # Invalid pixels take no part: the lowest value for the maximum, the highest for the minimum.
    high = cv2.dilate(np.where(invalid, np.float32(-1e6), disp).astype(np.float32), kernel)
    low = cv2.erode(np.where(invalid, np.float32(1e6), disp).astype(np.float32), kernel)
    return np.where(high - low > jump, np.nan, disp).astype(np.float32)


def untextured(image: np.ndarray, block: int, min_texture: float) -> np.ndarray:
    """``(H, W)`` bool: where the grey-level standard deviation over a ``block × block`` window
    of ``image`` is under ``min_texture``. A matcher has nothing to match there: semi-global
    matching carries a textured object's disparity along its rows over a plain table, as
    streaks at the object's depth joined to it."""
    import cv2

    grey = _grey(image).astype(np.float32)
    mean = cv2.blur(grey, (block, block))
    variance = cv2.blur(grey * grey, (block, block)) - mean * mean
    return variance < np.float32(min_texture) ** 2


def points_from_disparity(disp: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                          baseline: float, *, near: float = NEAR, far: float = FAR,
                          camera_to_world: np.ndarray | None = None) -> Cloud:
    """Reproject a disparity map: ``z = fx·B/d``, ``x = (u − cx)·z/fx``, ``y = (v − cy)·z/fy``;
    points outside ``[near, far]`` are dropped. Only valid pixels are touched."""
    flat = disp.ravel()
    # z in [near, far]  <=>  d in [fx·B/far, fx·B/near]; NaN fails both comparisons.
    low, high = fx * baseline / far, fx * baseline / near
    pixels = np.flatnonzero((flat >= low) & (flat <= high))
    z = np.float32(fx * baseline) / flat[pixels].astype(np.float32, copy=False)
    return _cloud(pixels, z, disp.shape, fx, fy, cx, cy, camera_to_world)


def points_from_depth(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, *,
                      depth_scale: float = 1.0, near: float = 0.0, far: float = np.inf,
                      camera_to_world: np.ndarray | None = None) -> Cloud:
    """Back-project a depth image (``depth · depth_scale`` metres along the optical axis;
    0, NaN and out-of-range pixels are dropped)."""
    z = depth.ravel().astype(np.float32) * np.float32(depth_scale)
    pixels = np.flatnonzero((z > max(near, 0.0)) & (z <= far))
    return _cloud(pixels, z[pixels], depth.shape, fx, fy, cx, cy, camera_to_world)


def _cloud(pixels, z, shape, fx, fy, cx, cy, camera_to_world) -> Cloud:
    """Scene clouds are float32 (a third of a million points per VGA image; depth noise is
    far above float32's resolution); the chosen object is promoted to float64 later."""
    v, u = np.divmod(pixels.astype(np.int32), np.int32(shape[1]))
    points = np.empty((len(z), 3), np.float32)
    points[:, 0] = (u - np.float32(cx)) * (z / np.float32(fx))
    points[:, 1] = (v - np.float32(cy)) * (z / np.float32(fy))
    points[:, 2] = z
    if camera_to_world is not None:
        pose = np.asarray(camera_to_world, np.float32)
        points = points @ pose[:3, :3].T + pose[:3, 3]
    return Cloud(points, pixels, tuple(shape), z)


def rectify(left: np.ndarray, right: np.ndarray, K1, D1, K2, D2, R, T):
    """Rectify an unrectified pair with OpenCV; returns the rectified images and the
    rectified intrinsics ``(fx, fy, cx, cy, baseline)`` and the rotation from the original
    left camera to the rectified one."""
    import cv2

    size = (left.shape[1], left.shape[0])
    K1, K2, R, T = (np.asarray(a, float) for a in (K1, K2, R, T))
    D1, D2 = (np.asarray(d, float) for d in (D1, D2))
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(K1, D1, K2, D2, size, R, T.reshape(3, 1),
                                                alpha=0)
    maps = [cv2.initUndistortRectifyMap(K, D, Ri, Pi, size, cv2.CV_32FC1)
            for K, D, Ri, Pi in ((K1, D1, R1, P1), (K2, D2, R2, P2))]
    rectified = [cv2.remap(image, *m, cv2.INTER_LINEAR) for image, m in zip((left, right), maps,
                                                                            strict=True)]
    fx, fy, cx, cy = P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2]
    baseline = -P2[0, 3] / P2[0, 0]
    return rectified[0], rectified[1], (fx, fy, cx, cy, baseline), R1
