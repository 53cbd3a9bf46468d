"""Put a target mask's outline where the colour is half-way between the target and its background.

Optics blur, chroma subsampling (YUY2 averages the colour of pixel pairs) and
motion blur mix the target's colour into the pixels just outside it. A colour
test that accepts a pixel with a little of the target's colour in it therefore
grows the mask by a pixel or so all round -- enough to bias the silhouette of a
150 px block by ~1 % (its apparent size, hence its distance or the depth-scale
check). For a symmetric blur the true edge is where a pixel is half target,
half background, so each pixel within ``band`` px of the outline is re-decided
by its mixing fraction

    alpha = ((c - b) . (t - b)) / |t - b|^2,   in the mask  <=>  alpha >= 0.5,

with ``c`` its colour, ``t`` the mean colour of the mask pixels more than
``band`` px inside within a ``window`` x ``window`` neighbourhood (the adjacent
face: faces are shaded differently) and ``b`` the mean of the non-mask pixels
more than ``band`` px outside it. Pixels whose ``|t - b|`` is below
``min_contrast`` grey levels (the colours do not tell them apart) keep their
label. Colours are RGB 0..255; the mask and the image are the same window.
"""

from __future__ import annotations

import cv2
import numpy as np

from servo_app.perception.fast_arrays import nonzero_yx


def settle_boundary(
    mask: np.ndarray,
    color: np.ndarray,
    band: int = 1,
    window: int = 7,
    min_contrast: float = 12.0,
) -> np.ndarray:
    """The bool ``mask`` (h, w) with its outline pixels re-decided on ``color`` (h, w, 3) (module doc)."""
    if band <= 0 or not np.any(mask):
        return mask
    # only the mask's bounding box, grown by what the filters below reach, can change
    m8 = mask.view(np.uint8) if mask.dtype == np.bool_ else np.ascontiguousarray(mask, dtype=np.uint8)
    x, y, w, h = cv2.boundingRect(m8)
    r = window // 2 + band + 2
    x0, y0 = max(0, x - r), max(0, y - r)
    x1, y1 = min(mask.shape[1], x + w + r), min(mask.shape[0], y + h + r)
    if (x1 - x0) * (y1 - y0) < 0.8 * mask.size:
        out = np.asarray(mask, dtype=bool).copy()
        out[y0:y1, x0:x1] = settle_boundary(
            mask[y0:y1, x0:x1], color[y0:y1, x0:x1], band, window, min_contrast
        )
        return out
    k_band = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    k_core = np.ones((2 * band + 3, 2 * band + 3), np.uint8)
    edge = (cv2.dilate(m8, k_band) > 0) & ~(cv2.erode(m8, k_band, borderValue=0) > 0)
    if not np.any(edge):
        return mask
    inside = cv2.erode(m8, k_core, borderValue=0)
    outside = 1 - cv2.dilate(m8, k_core)
    size = (window, window)
    f32 = cv2.CV_32F  # sums of whole grey levels: exact in float32
    n_in = cv2.boxFilter(inside, f32, size, normalize=False)
    n_out = cv2.boxFilter(outside, f32, size, normalize=False)
    ys, xs = nonzero_yx(edge & (n_in > 0) & (n_out > 0))
    if len(ys) == 0:
        return mask
    col = color if color.dtype == np.uint8 else np.asarray(color, dtype=np.float32)
    flat = ys * mask.shape[1] + xs  # the filters are read at these pixels only

    def mean_colour(part: np.ndarray, count: np.ndarray) -> np.ndarray:
        """(N, 3) mean colour of the ``part`` (0/1) pixels around each pixel of ``flat``."""
        sums = cv2.boxFilter(cv2.copyTo(col, part), f32, size, normalize=False)  # colour where part is 1
        return sums.reshape(-1, 3)[flat] / count.ravel()[flat][:, None]

    t = mean_colour(inside, n_in)
    b = mean_colour(outside, n_out)
    d = t - b
    contrast2 = np.einsum("ij,ij->i", d, d)
    alpha = np.einsum("ij,ij->i", col[ys, xs].astype(np.float32) - b, d) / np.maximum(contrast2, 1e-6)
    decided = contrast2 >= min_contrast**2
    out = np.array(mask, dtype=bool, order="C")  # a copy
    out.ravel()[flat[decided]] = alpha[decided] >= 0.5
    return out
