"""Wall-clock timing and the machine's speed now, shared by the benchmark scripts (run as
``python benchmarks/<script>.py``, which puts this folder on ``sys.path``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import torch


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 3) -> list[float]:
    """Wall times (ms) of ``repeats`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def _best_gflops(fn: Callable[[], object], flop: float, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return flop / best / 1e9


def peak_gflops(threads: int, repeats: int = 10) -> dict[str, float]:
    """This machine's best fp32 GFLOP/s at ``threads``, now: a 2048³ matmul and a 3×3 depthwise
    convolution of 192 channels at 56×56 (an EfficientNet stage's shape). A VM's speed can move
    within minutes; a table of timings carries this reading beside it. torch's thread count is
    restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    x, w = torch.randn(1, 192, 56, 56), torch.randn(192, 1, 3, 3)
    try:
        with torch.no_grad():
            return {
                "matmul": _best_gflops(lambda: torch.mm(a, b), 2 * 2048**3, repeats),
                "depthwise": _best_gflops(
                    lambda: torch.nn.functional.conv2d(x, w, padding=1, groups=192),
                    2 * 192 * 56 * 56 * 9,
                    repeats * 10,
                ),
            }
    finally:
        torch.set_num_threads(before)
