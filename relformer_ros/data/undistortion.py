"""Raw images of a distorted camera remapped onto a pinhole camera (what the localizer takes).

A camera driver publishes ``image_raw`` with the calibration of its lens in ``camera_info``:
K and the distortion coefficients D of a ``distortion_model``. ``Undistortion`` remaps such an
image, once per frame, onto a pinhole camera of the same size and principal point whose view
is the widest the raw image fills: the raw focal lengths scaled down (a barrel lens sees more
than its K) or up until every border pixel's ray lands in the raw image, then each axis on its
own as far as it still does. No black border, whose curved edge would give the local features
keypoints that belong to no scene point; found by projecting rays through the lens model,
which, unlike OpenCV's crop (it inverts the model iteratively), stays right for wide-angle
lenses. A pinhole view wider than ``MAX_FOV_DEG`` (a wide fisheye) is narrowed to it, since a
pinhole image stretches the edge of such a view without bound. A calibration whose undistorted
view lies partly outside the raw image, spans little of it or folds back on itself (nonsense
coefficients, or another camera's) is refused. The maps are computed once per calibration.

Supported models: ``plumb_bob`` (4 or 5 coefficients, or more when those after the fifth are
zero) and ``rational_polynomial`` (8, 12 or 14: OpenCV's radial-tangential model with thin
prism and tilt terms, as some drivers publish) and ``equidistant`` (fisheye, 4). A fisheye is
never a pinhole, even with D = 0; the others are. Intrinsics here follow ``Intrinsics`` (pixel
centres at +0.5); OpenCV's matrices put them on integers (``message_edge.intrinsics_to_k``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import cv2
import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.message_edge import intrinsics_from_k, intrinsics_to_k

RADIAL_TANGENTIAL = {"plumb_bob": (4, 5), "rational_polynomial": (8, 12, 14)}
"""Models OpenCV's ``initUndistortRectifyMap`` takes, with the coefficient counts it reads."""
FISHEYE = {"equidistant": (4,)}
SUPPORTED_MODELS = (*RADIAL_TANGENTIAL, *FISHEYE)
MAX_FOV_DEG = 120.0
"""Widest field of view (either axis) of the pinhole camera a lens is undistorted onto."""
MIN_INSIDE = 0.98
"""Least share of the undistorted view that must come from inside the raw image."""
MIN_EXTENT = 0.25
"""Least share of the raw image's width and height the undistorted view must span (a lens
whose rays all meet near one pixel makes a view of one colour)."""
MAX_COEFFICIENTS = 14
"""The most coefficients any model takes (OpenCV's rational model with prism and tilt)."""
MAX_ZOOM = 2.0
"""Narrowest target searched, as a factor on the raw focal lengths (a quarter of the raw
camera's view): a lens that fills no wider view is refused."""
BORDER_STEP = 4
"""Spacing in pixels of the border pixels at which a target view is checked (``_fits``)."""
BORDER_MARGIN_PX = 0.25
"""How far inside the raw image's edge the checked border pixels' rays must land (the rays
between them bulge out by up to ~0.2 px on a wide-angle lens)."""
SAMPLES = 33
"""Points per spoke at which a target view's order is checked (``_fits``)."""
BISECTIONS = 14
"""Halvings (in log scale) of the search for the widest view the lens fills."""
MAX_PIXEL_ASPECT = 1.25
"""Most the target's pixel shape (fx / fy) may differ from the raw one's, either way."""


class DistortionError(ValueError):
    """A calibration that cannot be undistorted; the message says why."""


def distortion_mode(setting: str, image_topic: str) -> str:
    """``undistort`` or ``rectified``: the ``image_distortion`` setting, with ``auto`` read
    from the image topic's name (rectified for image_proc's ``image_rect``, ``image_rect_color``
    and the like, else raw)."""
    if setting != "auto":
        return setting
    return "rectified" if image_topic.rsplit("/", 1)[-1].startswith("image_rect") else "undistort"


def needs_undistortion(model: str, coefficients) -> bool:
    """Whether images of this lens are not pinhole images already (a fisheye never is)."""
    return model in FISHEYE or bool(np.any(np.asarray(coefficients, np.float64)))


def opencv_coefficients(model: str, coefficients) -> np.ndarray:
    """D as OpenCV reads it for ``model`` (trailing zeros dropped or padded)."""
    counts = {**RADIAL_TANGENTIAL, **FISHEYE}.get(model)
    if counts is None:
        raise DistortionError(
            f"distortion model {model!r} is not supported ({', '.join(SUPPORTED_MODELS)})"
        )
    d = np.asarray(coefficients, np.float64).reshape(-1)
    used = next((n for n in counts if n >= d.size), counts[-1])
    if not np.all(np.isfinite(d)) or d.size < counts[0] or np.any(d[used:]):
        takes = " or ".join(map(str, counts))
        raise DistortionError(
            f"{model} takes {takes} finite coefficients (zeros after them), got {d.tolist()}"
        )
    return np.concatenate([d[:used], np.zeros(used - min(used, d.size))])


def _scaled(k: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """``k`` with its focal lengths multiplied by ``sx`` and ``sy`` (principal point kept)."""
    out = k.copy()
    out[0, 0] *= sx
    out[1, 1] *= sy
    return out


def _project(k: np.ndarray, model: str, d: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """(N, 2) raw pixels (OpenCV's coordinates) the lens images the (N, 3) rays at."""
    zero = np.zeros(3)
    if model in FISHEYE:
        uv, _ = cv2.fisheye.projectPoints(rays[:, None], zero, zero, k, d)
    else:
        uv, _ = cv2.projectPoints(rays, zero, zero, k, d)
    return uv.reshape(-1, 2)


@dataclasses.dataclass(frozen=True)
class _Probe:
    """The target pixels a view is checked at (OpenCV's centres): ``pixels[:n_border]`` its
    border (every BORDER_STEP px), then ``SAMPLES - 1`` points along each of ``n_spokes``
    spokes from the principal point to the corners and edge midpoints. The same for every
    scale the search tries (the principal point is kept), so made once."""

    pixels: np.ndarray
    n_border: int
    n_spokes: int

    @classmethod
    def of(cls, size: tuple[int, int], centre: np.ndarray) -> _Probe:
        w, h = size[0] - 1.0, size[1] - 1.0
        xs = np.append(np.arange(0, size[0] - 1, BORDER_STEP, dtype=np.float64), w)
        ys = np.append(np.arange(0, size[1] - 1, BORDER_STEP, dtype=np.float64), h)
        border = np.concatenate(
            [
                np.column_stack([xs, np.zeros_like(xs)]),
                np.column_stack([xs, np.full_like(xs, h)]),
                np.column_stack([np.zeros_like(ys), ys]),
                np.column_stack([np.full_like(ys, w), ys]),
            ]
        )
        ends = np.array([[x, y] for x in (0.0, w / 2, w) for y in (0.0, h / 2, h)])
        ends = ends[np.linalg.norm(ends - centre, axis=1) >= 1.0]  # one on the centre: none
        t = np.linspace(0.0, 1.0, SAMPLES)[1:, None, None]
        spokes = (centre + t * (ends - centre)).reshape(-1, 2)
        return cls(np.concatenate([border, spokes]), len(border), len(ends))


def _fits(target_k: np.ndarray, k: np.ndarray, model: str, d: np.ndarray, size, probe) -> bool:
    """Whether the pinhole camera ``target_k`` sees only what the raw image does: every border
    pixel's ray lands in it, and along spokes from the principal point to the border the lens
    keeps its order (a model past the radius where it turns back would mirror the edge in)."""
    pixels = probe.pixels
    rays = np.column_stack(
        [
            (pixels[:, 0] - target_k[0, 2]) / target_k[0, 0],
            (pixels[:, 1] - target_k[1, 2]) / target_k[1, 1],
            np.ones(len(pixels)),
        ]
    )
    uv = _project(k, model, d, rays)
    if not np.all(np.isfinite(uv)):
        return False
    edge = uv[: probe.n_border]
    w, h = size
    margin = BORDER_MARGIN_PX - 0.5  # from the image's edge (OpenCV's centres on integers)
    inside = (edge >= margin) & (edge <= [w - 1 - margin, h - 1 - margin])
    spoke_uv = uv[probe.n_border :]
    radii = np.linalg.norm(spoke_uv - k[:2, 2], axis=1).reshape(SAMPLES - 1, probe.n_spokes)
    return bool(np.all(inside) and np.all(np.diff(radii, axis=0) > 0))


def _least_fit(fits: Callable[[float], bool], lo: float, hi: float) -> float:
    """The least scale in [lo, hi] that ``fits`` (``hi`` does), by bisection in log scale."""
    if fits(lo):
        return lo
    for _ in range(BISECTIONS):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return hi


def _target_k(raw: Intrinsics, model: str, d: np.ndarray) -> np.ndarray:
    """The widest pinhole view the lens fills: the raw K with its focal lengths scaled
    (principal point kept) to the least scale that ``_fits``, then each axis on its own as far
    as it still fits (pixels at most MAX_PIXEL_ASPECT from the raw ones' shape); neither field
    of view wider than MAX_FOV_DEG. The raw K where no scale up to MAX_ZOOM fits (a calibration
    ``_check_view`` then refuses)."""
    size, k = (raw.width, raw.height), intrinsics_to_k(raw)
    limit = math.tan(math.radians(MAX_FOV_DEG) / 2.0)
    wide_x, wide_y = size[0] / (2.0 * limit * k[0, 0]), size[1] / (2.0 * limit * k[1, 1])
    widest = max(wide_x, wide_y)

    probe = _Probe.of(size, k[:2, 2])

    def fits(sx: float, sy: float) -> bool:
        return _fits(_scaled(k, sx, sy), k, model, d, size, probe)

    zooms = np.geomspace(widest, max(MAX_ZOOM, widest), 16)
    start = next((float(z) for z in zooms if fits(z, z)), None)
    if start is None:
        return k
    both = _least_fit(lambda v: fits(v, v), widest, start)
    # the axes are coupled (a wider view across moves the bottom edge a little): y is held a
    # hair narrower while x widens, then found again
    held = min(start, both * 1.001)
    sx = _least_fit(lambda v: fits(v, held), max(wide_x, both / MAX_PIXEL_ASPECT), held)
    sy = _least_fit(lambda v: fits(sx, v), max(wide_y, both / MAX_PIXEL_ASPECT), held)
    return _scaled(k, sx, sy)


def _float_maps(
    raw: Intrinsics, model: str, d: np.ndarray, target: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """For each target pixel, the raw pixel (x, y maps, OpenCV's coordinates) its ray hits."""
    size, k, new_k = (target.width, target.height), intrinsics_to_k(raw), intrinsics_to_k(target)
    if model in FISHEYE:
        return cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), new_k, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(k, d, None, new_k, size, cv2.CV_32FC1)


def _check_view(raw: Intrinsics, what: str, mx: np.ndarray, my: np.ndarray) -> None:
    """DistortionError unless the target's view lies in the raw image, spans enough of it and
    keeps its order (no fold: a lens model past the radius where it turns back)."""
    w, h = raw.width, raw.height
    inside = (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5)
    share = float(np.mean(inside))
    if share < MIN_INSIDE:
        raise DistortionError(
            f"{what}: {100 * (1 - share):.0f} % of the undistorted view lies outside the raw "
            "image (the calibration of another camera, or wrong coefficients)"
        )
    extent = min((np.ptp(mx[inside]) + 1) / w, (np.ptp(my[inside]) + 1) / h)
    if extent < MIN_EXTENT:
        raise DistortionError(
            f"{what}: the undistorted view spans {100 * extent:.0f} % of the raw image (wrong "
            "coefficients)"
        )
    rows, cols = mx[[0, mx.shape[0] // 2, -1]], my[:, [0, my.shape[1] // 2, -1]]
    if not (np.all(np.diff(rows, axis=1) > 0) and np.all(np.diff(cols, axis=0) > 0)):
        raise DistortionError(
            f"{what}: the lens model folds back within the view (wrong coefficients)"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Undistortion:
    """The remap of ``raw`` images (distortion ``model``, ``coefficients``) onto ``target``."""

    raw: Intrinsics
    model: str
    coefficients: tuple[float, ...]
    target: Intrinsics
    _maps: tuple[np.ndarray, np.ndarray] = dataclasses.field(repr=False)

    @classmethod
    def of(cls, raw: Intrinsics, model: str, coefficients) -> Undistortion:
        """The undistortion of a calibrated camera (DistortionError for an unsupported model,
        a wrong number of coefficients, or a lens whose undistorted view is degenerate or
        lies partly outside the raw image)."""
        d = opencv_coefficients(model, coefficients)
        target = intrinsics_from_k(raw.width, raw.height, _target_k(raw, model, d))
        mx, my = _float_maps(raw, model, d, target)
        _check_view(raw, f"{model} {d.tolist()}", mx, my)
        return cls(raw, model, tuple(d.tolist()), target, cv2.convertMaps(mx, my, cv2.CV_16SC2))

    def resized(self, width: int, height: int) -> Undistortion:
        """The same lens seen at ``width`` x ``height`` (a depth image of another size aligned
        with the raw one): raw and target cameras scaled."""
        if (width, height) == (self.raw.width, self.raw.height):
            return self
        return _resized(self, width, height)

    def apply(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        """``image`` (H, W[, C]) of the raw camera seen by the target camera; ``nearest`` for
        data that must not be blended (depth)."""
        if image.shape[:2] != (self.raw.height, self.raw.width):
            raise DistortionError(
                f"image {image.shape[1]}x{image.shape[0]} is not of the calibrated camera "
                f"{self.raw.width}x{self.raw.height}"
            )
        interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, *self._maps, interpolation, borderMode=cv2.BORDER_CONSTANT)


@functools.lru_cache(maxsize=2)
def _resized(u: Undistortion, width: int, height: int) -> Undistortion:
    raw, target = u.raw.scaled(width, height), u.target.scaled(width, height)
    mx, my = _float_maps(raw, u.model, np.asarray(u.coefficients), target)
    return Undistortion(raw, u.model, u.coefficients, target, cv2.convertMaps(mx, my, cv2.CV_16SC2))


@functools.lru_cache(maxsize=4)
def _undistortion_or_error(
    raw: Intrinsics, model: str, coefficients: tuple[float, ...]
) -> Undistortion | str:
    try:
        return Undistortion.of(raw, model, coefficients)
    except DistortionError as e:
        return str(e)


def undistortion_of(raw: Intrinsics, model: str, coefficients: tuple[float, ...]) -> Undistortion:
    """``Undistortion.of``, computed once per calibration, refusals too (a camera_info comes
    with every frame)."""
    result = _undistortion_or_error(raw, model, tuple(coefficients))
    if isinstance(result, str):
        raise DistortionError(result)
    return result
