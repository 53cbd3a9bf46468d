"""Segmented depth -> point cloud in the camera optical frame (metres).

Back-projection is the pinhole model of the (aligned, undistorted) depth
stream: ``p = z · K^-1 [u, v, 1]^T`` with ``z`` the metric z-depth. Invalid
depth (NaN, <= 0) is skipped. open3d is used for voxel down-sampling and
normals; it is imported on first use (:func:`open3d`), so importing the
perception modules -- and the CLI -- stays fast (open3d alone takes ~1.4 s).
"""

from __future__ import annotations

import functools
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.fast_arrays import nonzero_yx

if TYPE_CHECKING:
    import open3d as o3d


@functools.cache
def open3d() -> ModuleType:
    """The ``open3d`` module, imported once on first use: logging reduced to errors, one CPU thread.

    One thread makes open3d's results a function of its inputs alone. Its parallel
    reductions (oneTBB, which ``OMP_NUM_THREADS`` does not limit), e.g. the normal
    equations of ``registration_icp``, add the per-thread partial sums in an order
    that depends on how the work was shared among the threads, i.e. on the machine's
    load at that moment: the same ICP then differs in the last bits from call to
    call, and a near-tie later in the pipeline can turn that into a different pose.
    The limit is process-wide (``open3d.utility.set_max_threads``, open3d >= 0.20).
    """
    import open3d as module

    module.utility.set_verbosity_level(module.utility.VerbosityLevel.Error)
    module.utility.set_max_threads(1)
    return module


def registration() -> Any:
    """``open3d.pipelines.registration`` (imports open3d on first use)."""
    return open3d().pipelines.registration


def backproject(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    mask: np.ndarray | None = None,
    z_range: tuple[float, float] = (0.05, 5.0),
    step: int = 1,
    offset: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """(N, 3) float64 camera-frame points (m) of the pixels in ``mask`` with valid depth.

    Args:
        depth: HxW float32 metres, NaN invalid.
        intrinsics: of the depth image (aligned to colour).
        mask: optional HxW bool; default all pixels.
        z_range: depths outside [near, far] metres are dropped.
        step: take every ``step``-th pixel in u and v (1 = all).
        offset: (x0, y0) of ``depth`` in the full image when it is a crop (ROI).
    """
    d = depth[::step, ::step]
    ok = np.isfinite(d) & (d > z_range[0]) & (d < z_range[1])
    if mask is not None:
        ok &= mask[::step, ::step]
    v, u = nonzero_yx(ok)
    z = d[ok].astype(np.float64)  # row-major, as (v, u)
    u = u.astype(np.float64) * step + offset[0]
    v = v.astype(np.float64) * step + offset[1]
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=1)


def to_o3d(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """open3d cloud from (N, 3) points (and optional normals), float64."""
    o3d_ = open3d()
    pc = o3d_.geometry.PointCloud()
    pc.points = o3d_.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    if normals is not None:
        pc.normals = o3d_.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    return pc


def voxel_down(points: np.ndarray, voxel: float) -> np.ndarray:
    """Voxel-grid down-sampling (centroid per voxel) of (N, 3) points; ``voxel`` in metres."""
    if voxel <= 0 or len(points) == 0:
        return points
    return np.asarray(to_o3d(points).voxel_down_sample(voxel).points)


def with_normals(points: np.ndarray, radius: float, max_nn: int = 20) -> o3d.geometry.PointCloud:
    """Cloud with normals estimated by PCA over a hybrid radius/kNN neighbourhood, oriented to the camera."""
    pc = to_o3d(points)
    pc.estimate_normals(open3d().geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return pc
