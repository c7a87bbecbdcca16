"""Grasp geometry: the one place where roigd's grasp convention is stated.

Convention (see ``docs/conventions.md``)
----------------------------------------
A grasp is a row ``(x, y, w, h, theta)``:

- ``x, y``: centre in pixels; x to the right, y downwards; the centre of the
  top-left pixel is ``(0, 0)``.
- ``w``: the gripper opening, the side along which the fingers close (pixels).
  The two sides of length ``h`` are the *opening edges*, where the fingers are.
- ``h``: the jaw size, the side along the fingers' width (pixels).
- ``theta``: direction of the ``w`` side in degrees, counter-clockwise *as seen
  on the screen* (``theta = -atan2(dy, dx)`` of the w side), normalised to
  ``[-90, 90)``. A grasp turned by 180 degrees is the same grasp.

Corners, with ``u = (cos t, -sin t)`` (w direction on screen) and
``v = (sin t, cos t)`` (h direction)::

    p0 = c - w/2 u - h/2 v      p1 = c + w/2 u - h/2 v
    p2 = c + w/2 u + h/2 v      p3 = c - w/2 u + h/2 v

so ``p0 -> p1`` runs along w and ``p1 -> p2`` along h (Cornell's order).

Shapes: ``N``, ``M`` grasps; grasps are ``(N, 5)`` float arrays, corners are
``(N, 4, 2)``.
"""

from __future__ import annotations

import numpy as np

GRASP_FIELDS = ("x", "y", "w", "h", "theta")
ANGLE_PERIOD = 180.0
"""Grasps repeat every 180 degrees."""

RECT_METRIC_IOU = 0.25
RECT_METRIC_ANGLE = 30.0

_EPS = 1e-9


def as_grasps(grasps: np.ndarray | list) -> np.ndarray:
    """Return ``grasps`` as a float64 array of shape (N, 5)."""
    arr = np.asarray(grasps, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 5), dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ValueError(f"grasps must have shape (N, 5), got {arr.shape}")
    return arr


def normalize_angle(theta: np.ndarray | float) -> np.ndarray | float:
    """Map angles (degrees) to ``[-90, 90)``, the grasp's 180-degree period."""
    out = np.mod(np.asarray(theta, dtype=np.float64) + 90.0, ANGLE_PERIOD) - 90.0
    # np.mod can return exactly 180 - tiny for tiny negative inputs: fold it.
    out = np.where(out >= 90.0, out - ANGLE_PERIOD, out)
    return out if np.ndim(out) else float(out)


def angle_difference(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    """Absolute difference of grasp angles (degrees) modulo 180, in ``[0, 90]``."""
    d = np.abs(normalize_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)))
    return d if np.ndim(d) else float(d)


def normalize_grasps(grasps: np.ndarray) -> np.ndarray:
    """Return a copy of (N, 5) grasps with theta in ``[-90, 90)``."""
    out = as_grasps(grasps).copy()
    out[:, 4] = normalize_angle(out[:, 4])
    return out


def grasps_to_corners(grasps: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) in pixels, ordered p0..p3 as in the module docstring."""
    g = as_grasps(grasps)
    t = np.deg2rad(g[:, 4])
    c, s = np.cos(t), np.sin(t)
    u = np.stack([c, -s], axis=1) * (g[:, 2:3] / 2.0)
    v = np.stack([s, c], axis=1) * (g[:, 3:4] / 2.0)
    centre = g[:, :2]
    return np.stack([centre - u - v, centre + u - v, centre + u + v, centre - u + v], axis=1)


def corners_to_grasps(corners: np.ndarray) -> np.ndarray:
    """Fit (N, 5) grasps to corners (N, 4, 2) listed p0..p3 (p0->p1 along w).

    Quadrilaterals that are not exact rectangles (hand labels) get the mean of
    each pair of opposite sides and the mean direction of the two w sides.
    """
    p = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    centre = p.mean(axis=1)
    w_vec = ((p[:, 1] - p[:, 0]) + (p[:, 2] - p[:, 3])) / 2.0
    w = (np.linalg.norm(p[:, 1] - p[:, 0], axis=1) + np.linalg.norm(p[:, 2] - p[:, 3], axis=1)) / 2.0
    h = (np.linalg.norm(p[:, 2] - p[:, 1], axis=1) + np.linalg.norm(p[:, 3] - p[:, 0], axis=1)) / 2.0
    theta = -np.rad2deg(np.arctan2(w_vec[:, 1], w_vec[:, 0]))
    return np.stack([centre[:, 0], centre[:, 1], w, h, normalize_angle(theta)], axis=1)


def finger_points(grasps: np.ndarray) -> np.ndarray:
    """Centres of the two opening edges (where the fingers touch), shape (N, 2, 2)."""
    corners = grasps_to_corners(grasps)
    return np.stack([(corners[:, 0] + corners[:, 3]) / 2.0, (corners[:, 1] + corners[:, 2]) / 2.0], axis=1)


def points_in_grasps(points: np.ndarray, grasps: np.ndarray) -> np.ndarray:
    """Boolean (N, P): whether each of P points (P, 2) lies inside each grasp."""
    g = as_grasps(grasps)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    t = np.deg2rad(g[:, 4])[:, None]
    dx = pts[None, :, 0] - g[:, 0:1]
    dy = pts[None, :, 1] - g[:, 1:2]
    along_w = dx * np.cos(t) - dy * np.sin(t)
    along_h = dx * np.sin(t) + dy * np.cos(t)
    return (np.abs(along_w) <= g[:, 2:3] / 2.0 + _EPS) & (np.abs(along_h) <= g[:, 3:4] / 2.0 + _EPS)


def grasp_pixels(grasp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(P, 2) int pixels (x, y) of an (H, W) image whose centres lie inside one grasp.

    Only the pixels of the rectangle's bounding box are tested.
    """
    height, width = shape
    corners = grasps_to_corners(grasp)[0]
    lo = np.maximum(np.floor(corners.min(axis=0)).astype(int), 0)
    hi = np.minimum(np.ceil(corners.max(axis=0)).astype(int), [width - 1, height - 1])
    if np.any(hi < lo):
        return np.zeros((0, 2), dtype=int)
    ys, xs = np.mgrid[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1]
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
    return pts[points_in_grasps(pts, grasp)[0]]


def grasp_mask(grasp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Boolean (H, W) mask of the pixel centres that lie inside one grasp."""
    mask = np.zeros(shape, dtype=bool)
    pixels = grasp_pixels(grasp, shape)
    mask[pixels[:, 1], pixels[:, 0]] = True
    return mask


# ----------------------------------------------------------------------------
# Rotated IoU
# ----------------------------------------------------------------------------

def _clipped_boundary_integral(edges_from: np.ndarray, clip: np.ndarray, own_collinear: bool) -> np.ndarray:
    """Sum over the edges of one polygon, clipped to the other, of cross(start, end).

    ``edges_from`` and ``clip`` are (P, 4, 2) counter-clockwise (in x-right,
    y-down coordinates, i.e. positive shoelace) convex quads. Each edge of
    ``edges_from`` is clipped to ``clip`` by its four half-planes
    (Cyrus-Beck). An edge lying on an edge of ``clip`` counts only when
    ``own_collinear`` is set and both run the same way, so a shared boundary
    is counted once and a boundary between touching quads not at all.
    """
    start = edges_from[:, :, None, :]                       # (P, 4, 1, 2)
    seg = (np.roll(edges_from, -1, axis=1) - edges_from)[:, :, None, :]
    base = clip[:, None, :, :]                             # (P, 1, 4, 2)
    edge = (np.roll(clip, -1, axis=1) - clip)[:, None, :, :]
    rel = start - base
    n0 = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]  # (P, 4, 4)
    n1 = edge[..., 0] * seg[..., 1] - edge[..., 1] * seg[..., 0]
    edge_len = np.hypot(edge[..., 0], edge[..., 1])
    seg_len = np.hypot(seg[..., 0], seg[..., 1])
    parallel = np.abs(n1) <= 1e-9 * edge_len * seg_len
    # the tolerance is symmetric in the two edges, so that both calls (a's edges against b, b's
    # against a) agree on which pairs of near-coincident edges are one boundary
    on_line = parallel & (np.abs(n0) <= 1e-9 * edge_len * (1.0 + edge_len + seg_len))
    same_way = (edge[..., 0] * seg[..., 0] + edge[..., 1] * seg[..., 1]) > 0
    keep_on_line = on_line & same_way if own_collinear else np.zeros_like(on_line)
    outside = (parallel & ~on_line & (n0 < 0)) | (on_line & ~keep_on_line)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cross = np.where(parallel, 0.0, -n0 / np.where(parallel, 1.0, n1))
    t_lo = np.max(np.where(~parallel & (n1 > 0), t_cross, 0.0), axis=2).clip(0.0, 1.0)
    t_hi = np.min(np.where(~parallel & (n1 < 0), t_cross, 1.0), axis=2).clip(0.0, 1.0)
    valid = (t_hi > t_lo) & ~outside.any(axis=2)
    p_lo = start[:, :, 0, :] + t_lo[..., None] * seg[:, :, 0, :]
    p_hi = start[:, :, 0, :] + t_hi[..., None] * seg[:, :, 0, :]
    cross = p_lo[..., 0] * p_hi[..., 1] - p_hi[..., 0] * p_lo[..., 1]
    return np.where(valid, cross, 0.0).sum(axis=1)


def _intersection_areas(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact intersection areas of convex quads a, b (P, 4, 2), pairwise by row.

    Green's theorem over the boundary of the intersection: the parts of a's
    edges inside b plus the parts of b's edges inside a. No vertex sorting.
    """
    offset = a.mean(axis=1, keepdims=True)  # centre the pair for precision
    a, b = a - offset, b - offset
    total = _clipped_boundary_integral(a, b, True) + _clipped_boundary_integral(b, a, False)
    return np.clip(0.5 * total, 0.0, None)


def paired_rotated_iou(grasps_a: np.ndarray, grasps_b: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Exact IoU of rotated rectangles row by row: (N,) for (N, 5) and (N, 5).

    Pairs whose circumscribed circles do not meet are 0 without clipping; the
    rest are clipped exactly (each edge clipped to the other rectangle, area
    by Green's theorem), ``chunk`` pairs at a time. Rectangles of zero area
    have IoU 0 with everything.
    """
    ga, gb = as_grasps(grasps_a), as_grasps(grasps_b)
    if ga.shape != gb.shape:
        raise ValueError(f"paired grasps must have the same shape, got {ga.shape} and {gb.shape}")
    out = np.zeros(ga.shape[0], dtype=np.float64)
    area_a = np.abs(ga[:, 2] * ga[:, 3])
    area_b = np.abs(gb[:, 2] * gb[:, 3])
    reach = 0.5 * (np.hypot(ga[:, 2], ga[:, 3]) + np.hypot(gb[:, 2], gb[:, 3]))
    dist2 = (ga[:, 0] - gb[:, 0]) ** 2 + (ga[:, 1] - gb[:, 1]) ** 2
    rows = np.nonzero((dist2 < reach ** 2) & (area_a > 0) & (area_b > 0))[0]
    for start in range(0, rows.size, chunk):
        i = rows[start:start + chunk]
        inter = _intersection_areas(grasps_to_corners(ga[i]), grasps_to_corners(gb[i]))
        union = area_a[i] + area_b[i] - inter
        out[i] = np.clip(inter / np.maximum(union, _EPS), 0.0, 1.0)
    return out


def rotated_iou(grasps_a: np.ndarray, grasps_b: np.ndarray) -> np.ndarray:
    """Exact IoU (Jaccard index) of every pair of rotated rectangles, shape (N, M).

    ``grasps_a`` (N, 5) and ``grasps_b`` (M, 5) in roigd's convention; only
    pairs whose circumscribed circles meet are clipped (see
    :func:`paired_rotated_iou`).
    """
    ga, gb = as_grasps(grasps_a), as_grasps(grasps_b)
    out = np.zeros((ga.shape[0], gb.shape[0]), dtype=np.float64)
    if out.size == 0:
        return out
    ra = 0.5 * np.hypot(ga[:, 2], ga[:, 3])
    rb = 0.5 * np.hypot(gb[:, 2], gb[:, 3])
    dist2 = (ga[:, None, 0] - gb[None, :, 0]) ** 2 + (ga[:, None, 1] - gb[None, :, 1]) ** 2
    ii, jj = np.nonzero(dist2 < (ra[:, None] + rb[None, :]) ** 2)
    out[ii, jj] = paired_rotated_iou(ga[ii], gb[jj])
    return out


def rectangle_metric(predicted: np.ndarray, truth: np.ndarray,
                     iou_threshold: float = RECT_METRIC_IOU,
                     angle_threshold: float = RECT_METRIC_ANGLE) -> np.ndarray:
    """Boolean (N,): whether each predicted grasp matches some ground-truth grasp.

    A match needs rotated IoU > ``iou_threshold`` and an angle difference
    (modulo 180 degrees) < ``angle_threshold`` degrees.
    """
    pred, gt = as_grasps(predicted), as_grasps(truth)
    if pred.shape[0] == 0 or gt.shape[0] == 0:
        return np.zeros(pred.shape[0], dtype=bool)
    close = angle_difference(pred[:, None, 4], gt[None, :, 4]) < angle_threshold
    ok = np.zeros_like(close)
    rows, cols = np.nonzero(close)
    if rows.size:
        ious = rotated_iou(pred, gt)
        ok[rows, cols] = ious[rows, cols] > iou_threshold
    return ok.any(axis=1)


# ----------------------------------------------------------------------------
# Transforms consistent with the same transform of the image
# ----------------------------------------------------------------------------

def hflip_grasps(grasps: np.ndarray, width: int) -> np.ndarray:
    """Grasps of an image of ``width`` pixels flipped left-right (``img[:, ::-1]``)."""
    g = as_grasps(grasps).copy()
    g[:, 0] = (width - 1) - g[:, 0]
    g[:, 4] = normalize_angle(-g[:, 4])
    return g


def vflip_grasps(grasps: np.ndarray, height: int) -> np.ndarray:
    """Grasps of an image of ``height`` pixels flipped top-bottom (``img[::-1]``)."""
    g = as_grasps(grasps).copy()
    g[:, 1] = (height - 1) - g[:, 1]
    g[:, 4] = normalize_angle(-g[:, 4])
    return g


def rot90_grasps(grasps: np.ndarray, shape: tuple[int, int], k: int = 1) -> np.ndarray:
    """Grasps of an (H, W) image turned ``k`` quarter turns counter-clockwise.

    Matches ``np.rot90(image, k)`` (axes 0, 1), whose result is (W, H) for odd k.
    """
    g = as_grasps(grasps).copy()
    height, width = shape
    for _ in range(k % 4):
        x, y = g[:, 0].copy(), g[:, 1].copy()
        g[:, 0], g[:, 1] = y, (width - 1) - x
        g[:, 4] = normalize_angle(g[:, 4] + 90.0)
        height, width = width, height
    return g


def rotate_grasps(grasps: np.ndarray, angle: float, centre: tuple[float, float]) -> np.ndarray:
    """Grasps turned by ``angle`` degrees counter-clockwise on screen about ``centre`` (x, y)."""
    g = as_grasps(grasps).copy()
    a = np.deg2rad(angle)
    dx, dy = g[:, 0] - centre[0], g[:, 1] - centre[1]
    g[:, 0] = centre[0] + dx * np.cos(a) + dy * np.sin(a)
    g[:, 1] = centre[1] - dx * np.sin(a) + dy * np.cos(a)
    g[:, 4] = normalize_angle(g[:, 4] + angle)
    return g


def scale_grasps(grasps: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """Grasps of an image resized by ``sx`` (and ``sy``; same as ``sx`` if omitted).

    Pixel centres map as ``x' = (x + 0.5) sx - 0.5``. Unequal scales turn a
    rectangle into a parallelogram; the result is the rectangle fitted to the
    transformed corners.
    """
    sy = sx if sy is None else sy
    g = as_grasps(grasps)
    if abs(sx - sy) < 1e-12:
        out = g.copy()
        out[:, 0] = (g[:, 0] + 0.5) * sx - 0.5
        out[:, 1] = (g[:, 1] + 0.5) * sy - 0.5
        out[:, 2:4] *= sx
        return out
    corners = grasps_to_corners(g)
    corners[..., 0] = (corners[..., 0] + 0.5) * sx - 0.5
    corners[..., 1] = (corners[..., 1] + 0.5) * sy - 0.5
    return corners_to_grasps(corners)


def crop_grasps(grasps: np.ndarray, x0: float, y0: float) -> np.ndarray:
    """Grasps of the crop whose top-left pixel is ``(x0, y0)`` of the original."""
    g = as_grasps(grasps).copy()
    g[:, 0] -= x0
    g[:, 1] -= y0
    return g


def centres_inside(grasps: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Boolean (N,): grasp centre inside an (H, W) image (pixel centres 0..W-1)."""
    g = as_grasps(grasps)
    height, width = shape
    return (g[:, 0] >= -0.5) & (g[:, 0] < width - 0.5) & (g[:, 1] >= -0.5) & (g[:, 1] < height - 0.5)


def paired_box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """IoU of axis-aligned boxes (x1, y1, x2, y2) row by row: (N,) for (N, 4) and (N, 4).

    Any shapes ``(..., 4)`` that broadcast together work; the result has
    their broadcast shape without the last axis.
    """
    a = np.asarray(boxes_a, dtype=np.float64)
    b = np.asarray(boxes_b, dtype=np.float64)
    wh = np.clip(np.minimum(a[..., 2:], b[..., 2:]) - np.maximum(a[..., :2], b[..., :2]), 0.0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    union = area_a + (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1]) - inter
    return np.where(union > 0, inter / np.maximum(union, _EPS), 0.0)


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """IoU (N, M) of axis-aligned boxes (x1, y1, x2, y2) in pixels."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    return paired_box_iou(a[:, None, :], b[None, :, :])


def grasps_bounding_box(grasps: np.ndarray) -> np.ndarray:
    """Axis-aligned box (x1, y1, x2, y2) enclosing all corners of (N, 5) grasps."""
    corners = grasps_to_corners(grasps).reshape(-1, 2)
    return np.concatenate([corners.min(axis=0), corners.max(axis=0)])
