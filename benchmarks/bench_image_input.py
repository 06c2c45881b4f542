"""What a camera frame costs before it is localized: decoding its encoding into RGB and, for
raw images of a distorted lens, the undistortion.

Times ``relformer_ros.ros.conversions.image_to_rgb`` on messages of each camera encoding
(rgb8, bgr8, mono8, mono16, rgb16, YUV 4:2:2, Bayer 8/16 bit) and ``Undistortion.apply`` (plumb_bob,
k1 -0.25) at 640x480, 1280x720 and 1920x1080 on random pixels, and prints the median and p90
milliseconds per frame. The image callback decodes; the worker thread undistorts. The
``calibrate`` rows time ``Undistortion.of`` (the target camera's search and the maps), what a
new calibration costs the camera_info callback once (that lens and a wide-angle one). The node
leaves OpenCV's thread count at its default (all cores); ``--cv-threads 1`` times one core.

    .venv/bin/python benchmarks/bench_image_input.py --repeats 50
    .venv/bin/python benchmarks/bench_image_input.py --repeats 50 --cv-threads 1
"""

from __future__ import annotations

import argparse
import datetime

import cv2
import numpy as np
from sensor_msgs.msg import Image
from timing import time_calls

from relformer_ros.cpu import this_cpu
from relformer_ros.data.image_encodings import pixel_format
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.undistortion import Undistortion
from relformer_ros.ros import conversions

SIZES = ((640, 480), (1280, 720), (1920, 1080))
ENCODINGS = (
    "rgb8",
    "bgr8",
    "mono8",
    "mono16",
    "rgb16",
    "yuv422_yuy2",
    "bayer_rggb8",
    "bayer_rggb16",
)
LENS = ("plumb_bob", (-0.25, 0.06, 0.0, 0.0, 0.0))
WIDE = ("plumb_bob", (-0.35, 0.12, 0.0, 0.0, 0.0))  # fx = 300 at 640 px: ~94 degrees across


def _message(encoding: str, width: int, height: int, rng: np.random.Generator) -> Image:
    row = width * pixel_format(encoding).bytes_per_pixel
    msg = Image(width=width, height=height, encoding=encoding, step=row)
    msg.data = rng.integers(0, 256, row * height, dtype=np.uint8).tobytes()
    return msg


def _stats(ms: list[float]) -> str:
    return f"{np.median(ms):6.2f} / {np.percentile(ms, 90):6.2f}"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=50, help="timed calls per row")
    p.add_argument("--cv-threads", type=int, default=0, help="OpenCV threads (0: its default)")
    args = p.parse_args(argv)
    if args.cv_threads:
        cv2.setNumThreads(args.cv_threads)
    rng = np.random.default_rng(0)
    print(f"# {datetime.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}; {this_cpu().describe()}")
    print(f"# OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads; ms per frame, median / p90")
    print(f"{'step':<22}" + "".join(f"{f'{w}x{h}':>18}" for w, h in SIZES))
    for encoding in ENCODINGS:
        cells = []
        for w, h in SIZES:
            msg = _message(encoding, w, h, rng)
            cells.append(
                _stats(time_calls(lambda m=msg: conversions.image_to_rgb(m), args.repeats))
            )
        print(f"{'decode ' + encoding:<22}" + "".join(f"{c:>18}" for c in cells))
    cells = []
    for w, h in SIZES:
        und = Undistortion.of(Intrinsics(w, h, 0.8 * w, 0.8 * w, w / 2, h / 2), *LENS)
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        cells.append(_stats(time_calls(lambda u=und, x=rgb: u.apply(x), args.repeats)))
    print(f"{'undistort plumb_bob':<22}" + "".join(f"{c:>18}" for c in cells))
    for name, f, lens in (("plumb_bob", 0.8, LENS), ("wide", 300 / 640, WIDE)):
        cells = []
        for w, h in SIZES:
            raw = Intrinsics(w, h, f * w, f * w, w / 2, h / 2)
            repeats = max(3, args.repeats // 5)
            cells.append(_stats(time_calls(lambda r=raw, x=lens: Undistortion.of(r, *x), repeats)))
        print(f"{'calibrate ' + name:<22}" + "".join(f"{c:>18}" for c in cells))


if __name__ == "__main__":
    main()
