"""A cheap partial observation of the target: the colour blob of the block in a frame.

When the full pose cannot be estimated (the block cut by the image border, nearer than
the depth camera's minimum range, or seen by colour only) the image-based acquisition
phase (:mod:`servo_app.control.acquisition`) still needs to know where the block is in
the image. :class:`ColourBlobFinder` gives it: the pixels whose rg-chromaticity
``(R, G) / (R + G + B)`` is within ``max_chroma_distance`` of the target colour and
whose mean level is at least ``min_level``, on a grid of every ``stride``-th pixel;
their connected components; and the component that is the block -- the one nearest the
previous blob once there is one (tracking), else the largest. The result is a
:class:`~servo_app.perception.types.BlobObservation` (centroid and area in px of the
full image, bounding box, whether it touches the border, median depth in m).

It does not decide what the block is: the pose estimators do, with their model check.
When they judge a blob to be another object of the block's colour (a pink cube of
another size, something below the table), :meth:`ColourBlobFinder.exclude` remembers
where it is in the robot's base frame -- its viewing ray, and its surface point when
its depth was measured -- and later frames skip every blob within ``exclude_radius_m``
of it, seen from wherever the camera is then (:func:`same_object`). It also remembers the
other blobs it saw (:attr:`ColourBlobFinder.seen`, up to ``memory`` of them, each where it
was last seen), so that after an exclusion with no other blob in view :meth:`recall` says
where the next candidate was -- the image phase heads back to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.types import Frame, Intrinsics
from servo_app.perception.types import BlobObservation

#: Largest extent of a blob's place (m): bigger than any object of the block's kind.
MAX_RADIUS_M = 0.15


@dataclass(frozen=True)
class BlobPlace:
    """Where a blob is, in the robot's base frame.

    Attributes:
        point: the blob's point (m): at its median depth along the centroid's viewing ray when the
            depth was measured, else at the range where the block's largest face would cover the
            blob's area (right for the block seen whole, wrong by the size ratio for another object,
            but the same from similar views).
        radius_m: how far from ``point`` the same object may still be seen (m): half the blob's
            bounding-box diagonal at that range, at most ``MAX_RADIUS_M`` (a blob cut by the border
            without depth seems far away and large).
        measured: the range came from depth.
    """

    point: np.ndarray
    radius_m: float
    measured: bool


def blob_place(
    blob: BlobObservation, intrinsics: Intrinsics, T_base_camera: np.ndarray, face_area_m2: float
) -> BlobPlace:
    """The :class:`BlobPlace` of ``blob`` seen by a camera with ``intrinsics`` (px) at ``T_base_camera``
    (4x4, m; camera = optical frame); ``face_area_m2``: the block's largest face (m²)."""
    T = np.asarray(T_base_camera, dtype=np.float64)
    fx, fy = float(intrinsics.fx), float(intrinsics.fy)
    measured = math.isfinite(blob.depth_m) and blob.depth_m > 0
    z = blob.depth_m if measured else math.sqrt(fx * fy * face_area_m2 / max(1.0, float(blob.area_px)))
    ray = np.array([(blob.u - intrinsics.cx) / fx, (blob.v - intrinsics.cy) / fy, 1.0])
    u0, v0, u1, v1 = blob.bbox
    half = 0.5 * math.hypot(u1 - u0 + 1, v1 - v0 + 1) * z / fx
    return BlobPlace(T[:3, :3] @ (z * ray) + T[:3, 3], min(half, MAX_RADIUS_M), measured)


def same_object(a: BlobPlace, b: BlobPlace, min_radius_m: float, origin: np.ndarray | None = None) -> bool:
    """Whether two blob places may be one object: within the larger of their radii and
    ``min_radius_m`` (m) of each other -- their points when both ranges were measured, else (a range
    from an area is wrong by the size ratio, along the line of sight) ``b``'s point from the viewing
    ray through ``a``'s point from the camera centre ``origin`` (base frame, m; without it, the points)."""
    r = max(min_radius_m, a.radius_m, b.radius_m)
    if (a.measured and b.measured) or origin is None:
        return float(np.linalg.norm(a.point - b.point)) <= r
    o = np.asarray(origin, dtype=np.float64)
    d = a.point - o
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        return float(np.linalg.norm(a.point - b.point)) <= r
    w = b.point - o
    along = float(w @ d) / n
    return along > 0 and float(np.linalg.norm(w - along * d / n)) <= r


def _touching(a: BlobObservation, b: BlobObservation, margin_px: int) -> bool:
    """Whether the bounding boxes of two blobs overlap or come within ``margin_px`` of each other."""
    return not (
        a.bbox[2] + margin_px < b.bbox[0]
        or b.bbox[2] + margin_px < a.bbox[0]
        or a.bbox[3] + margin_px < b.bbox[1]
        or b.bbox[3] + margin_px < a.bbox[1]
    )


@dataclass(frozen=True)
class SeenBlob:
    """A blob as it was seen: the observation, the frame's ``intrinsics`` (px), the camera pose
    ``T_base_camera`` (4x4, m) and its :class:`BlobPlace`."""

    blob: BlobObservation
    intrinsics: Intrinsics
    T_base_camera: np.ndarray
    place: BlobPlace


@dataclass(frozen=True)
class BlobSettings:
    """How the blob is found (chromaticity in rg units, levels 0..255, px).

    Attributes:
        max_chroma_distance: largest rg-chromaticity distance of a blob pixel from the target colour.
        min_level: smallest mean grey level of a blob pixel (dark pixels have no reliable colour).
        min_area_px: smallest blob kept, px at full resolution.
        border_px: a blob within this of the image edge touches the border.
        stride: every ``stride``-th pixel of each row and column is classified.
        track_radius_px: a blob whose centroid is farther than this from the previous one is only
            taken when no blob is nearer (the previous blob is the reference while tracking).
        exclude_radius_m: a blob within this of an excluded one, or within the excluded blob's own
            extent (:func:`same_object`), is skipped, m.
        face_area_m2: the block's largest face (m²): the range of a blob without depth.
        min_face_area_m2: the block's smallest face (m²).
        max_range_m: the farthest the block is looked for (m): a blob clear of the image border smaller
            than the smallest face at this range is a fragment (an edge's highlight), not the block.
        memory: how many other blobs :attr:`ColourBlobFinder.seen` keeps (the largest of a frame, each
            at least 2 x ``min_area_px``, clear of the chosen blob's bounding box and, with depth, at
            least 30 % of the block's smallest face).
    """

    max_chroma_distance: float = 0.04
    min_level: float = 20.0
    min_area_px: int = 40
    border_px: int = 6
    stride: int = 2
    track_radius_px: float = 120.0
    exclude_radius_m: float = 0.04
    memory: int = 8
    face_area_m2: float = 0.005
    min_face_area_m2: float = 0.0015
    max_range_m: float = 1.5


class ColourBlobFinder:
    """The target's colour blob in a frame, with the previous blob as state (see module docstring).

    Args:
        target_rgb: the block's nominal colour (sRGB, 0..255).
        settings: thresholds (:class:`BlobSettings`).
    """

    def __init__(self, target_rgb: tuple[int, int, int] | np.ndarray, settings: BlobSettings | None = None):
        rgb = np.asarray(target_rgb, dtype=np.float64)
        s = float(rgb.sum())
        if rgb.shape != (3,) or s <= 0:
            raise ValueError(f"target colour must be 3 values 0..255 with a positive sum, got {target_rgb}")
        self.chroma = rgb[:2] / s
        self.settings = settings or BlobSettings()
        self._prev: tuple[float, float] | None = None
        #: blobs judged other objects of the block's colour (base frame), skipped until :meth:`reset`
        self.excluded: list[BlobPlace] = []
        #: the other blobs seen (not chosen, not excluded), each where it was last seen, newest last
        self.seen: list[SeenBlob] = []

    def reset(self) -> None:
        """Forget the previous blob, the excluded ones and the other blobs seen."""
        self._prev = None
        self.excluded = []
        self.seen = []

    def _block_sized(self, blob: BlobObservation, intrinsics: Intrinsics) -> bool:
        """Whether ``blob`` may be the block by its size: cut by the border, without depth, or covering
        at least 30 % of the block's smallest face at its measured depth (a side face of another object,
        a highlight, is smaller)."""
        if blob.touches_border or not (math.isfinite(blob.depth_m) and blob.depth_m > 0):
            return True
        area_m2 = blob.area_px * blob.depth_m**2 / (float(intrinsics.fx) * float(intrinsics.fy))
        return area_m2 >= 0.3 * self.settings.min_face_area_m2

    def _place(self, blob: BlobObservation, intrinsics: Intrinsics, T_base_camera: np.ndarray) -> BlobPlace:
        return blob_place(blob, intrinsics, T_base_camera, self.settings.face_area_m2)

    def _is_excluded(self, place: BlobPlace, origin: np.ndarray | None = None) -> bool:
        return any(same_object(place, e, self.settings.exclude_radius_m, origin) for e in self.excluded)

    def excludes(self, point: np.ndarray, origin: np.ndarray) -> bool:
        """Whether a base-frame ``point`` (m, e.g. a pose's block centre) seen from the camera centre
        ``origin`` (base frame, m) lies on an excluded blob (on its line of sight when the blob's range
        was not measured: a planar pose of another object is off along it)."""
        p = BlobPlace(np.asarray(point, dtype=np.float64), 0.0, False)
        return self._is_excluded(p, origin)

    @property
    def n_others(self) -> int:
        """Other blobs than the newest one found: in view in that frame (not excluded) or remembered."""
        return len([s for s in self.seen if not self._is_excluded(s.place, s.T_base_camera[:3, 3])])

    def recall(self) -> SeenBlob | None:
        """The newest other blob seen that is not excluded (where to look after an exclusion), or None."""
        for s in reversed(self.seen):
            if not self._is_excluded(s.place, s.T_base_camera[:3, 3]):
                return s
        return None

    def _remember(self, others: list[SeenBlob], chosen: BlobPlace, origin: np.ndarray) -> None:
        """Keep ``others`` as the newest sightings (an older one that may be the same object as a new
        one, or as the ``chosen`` blob, seen from the camera centre ``origin``, is dropped)."""
        r = self.settings.exclude_radius_m
        fresh = [o.place for o in others] + [chosen]
        kept = [s for s in self.seen if not any(same_object(f, s.place, r, origin) for f in fresh)]
        self.seen = (kept + others)[-max(0, int(self.settings.memory)) :] if self.settings.memory > 0 else []

    def exclude_point(self, point: np.ndarray) -> None:
        """Skip every blob on the line of sight through ``point`` (base frame, m: an estimated centre of
        another object, off along that line as a planar pose of it is) within ``exclude_radius_m``."""
        self.excluded.append(BlobPlace(np.asarray(point, dtype=np.float64).copy(), 0.0, False))
        self._prev = None

    def excludes_blob(self, blob: BlobObservation, intrinsics: Intrinsics, T_base_camera: np.ndarray) -> bool:
        """Whether ``blob`` (seen with ``intrinsics`` at ``T_base_camera``, 4x4 m) is on an excluded one."""
        origin = np.asarray(T_base_camera, dtype=np.float64)[:3, 3]
        return self._is_excluded(self._place(blob, intrinsics, T_base_camera), origin)

    def exclude(self, blob: BlobObservation, intrinsics: Intrinsics, T_base_camera: np.ndarray) -> None:
        """Skip ``blob`` (seen with ``intrinsics`` at ``T_base_camera``, 4x4 m) and every blob within
        ``exclude_radius_m`` of it from now on; the next :meth:`find` starts afresh (no previous blob)."""
        self.excluded.append(self._place(blob, intrinsics, T_base_camera))
        self._prev = None

    def find(self, frame: Frame, T_base_camera: np.ndarray | None = None) -> BlobObservation | None:
        """The block's blob in ``frame``, or None when no blob of the target colour is large enough.

        ``T_base_camera``: the camera pose at the frame (4x4, m); with it, blobs near an excluded one
        are skipped (without it, exclusions are not applied).
        """
        st = self.settings
        k = max(1, int(st.stride))
        color = frame.color
        if color.ndim != 3:  # a mono camera has no chromaticity
            return None
        rgb = color[::k, ::k].astype(np.float32)
        total = rgb.sum(axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = rgb[..., 0] / total
            g = rgb[..., 1] / total
        d2 = (r - self.chroma[0]) ** 2 + (g - self.chroma[1]) ** 2
        mask = (total >= 3.0 * st.min_level) & (d2 <= st.max_chroma_distance**2)
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        min_cells = max(1, math.ceil(st.min_area_px / (k * k)))
        h_img, w_img = color.shape[:2]
        i0 = frame.intrinsics
        inner_px = st.min_face_area_m2 * float(i0.fx) * float(i0.fy) / st.max_range_m**2
        inner_cells = max(min_cells, math.ceil(inner_px / (k * k)))
        b = st.border_px

        def bbox_of(i: int) -> tuple[int, int, int, int]:
            """Bounding box of component ``i`` in full-image px (inclusive)."""
            x, y, w, h = (int(v) for v in stats[i, :4])
            return (x * k, y * k, min(w_img - 1, (x + w) * k - 1), min(h_img - 1, (y + h) * k - 1))

        def cut(bbox: tuple[int, int, int, int]) -> bool:
            """The box comes within ``border_px`` of the image edge."""
            return bbox[0] <= b or bbox[1] <= b or bbox[2] >= w_img - 1 - b or bbox[3] >= h_img - 1 - b

        def big_enough(i: int) -> bool:
            area = int(stats[i, cv2.CC_STAT_AREA])
            return area >= min_cells and (area >= inner_cells or cut(bbox_of(i)))

        candidates = [i for i in range(1, n) if big_enough(i)]
        if not candidates:
            return None

        def observation(i: int) -> BlobObservation:
            area = int(stats[i, cv2.CC_STAT_AREA])
            bbox = bbox_of(i)
            depth = float("nan")
            if frame.depth is not None:
                z = frame.depth[::k, ::k][labels == i]
                z = z[np.isfinite(z) & (z > 0)]
                if z.size >= max(3, area // 4):  # most of the blob has depth
                    depth = float(np.median(z))
            u, v = float(centroids[i][0] * k), float(centroids[i][1] * k)
            return BlobObservation(u, v, area * k * k, bbox, cut(bbox), depth, w_img, h_img)

        seen: dict[int, BlobObservation] = {}
        places: dict[int, BlobPlace] = {}
        if T_base_camera is not None:  # where each blob is: exclusions, and the memory of the others
            by_area = sorted(candidates, key=lambda i: -stats[i, cv2.CC_STAT_AREA])
            candidates = by_area[: 1 + max(0, st.memory)]
            for i in candidates:
                seen[i] = observation(i)
                places[i] = self._place(seen[i], frame.intrinsics, T_base_camera)
            origin = np.asarray(T_base_camera, dtype=np.float64)[:3, 3]
            candidates = [i for i in candidates if not self._is_excluded(places[i], origin)]
            if not candidates:
                return None
        best = max(candidates, key=lambda i: stats[i, cv2.CC_STAT_AREA])
        if self._prev is not None:
            pu, pv = self._prev
            dist = {i: math.hypot(centroids[i][0] * k - pu, centroids[i][1] * k - pv) for i in candidates}
            near = [i for i in candidates if dist[i] <= st.track_radius_px]
            if near:
                best = max(near, key=lambda i: stats[i, cv2.CC_STAT_AREA])
        obs = seen.get(best) or observation(best)
        self._prev = (obs.u, obs.v)
        if T_base_camera is not None:
            T = np.asarray(T_base_camera, dtype=np.float64).copy()
            # a fragment of the chosen object (a highlight along its edge) is not another candidate
            others = [
                SeenBlob(seen[i], frame.intrinsics, T, places[i])
                for i in candidates
                if i != best
                and seen[i].area_px >= 2 * st.min_area_px
                and not _touching(seen[i], obs, 8)
                and self._block_sized(seen[i], frame.intrinsics)
            ]
            self._remember(others, places[best], origin)
        return obs
