"""The numpy twin of :func:`rbfm_sdk.models.diffusion.seeded_normal`: the same counter-based
standard-normal numbers for a seed, without torch (the ONNX planner draws its sampling noise
here, so the planner's process needs no torch: its import took 6.7 s of a 9.1 s planner
load on the loaded 2-core machine)."""

from __future__ import annotations

import math

import numpy as np


def _hash32_np(x: np.ndarray) -> np.ndarray:
    x = x & 0xFFFFFFFF
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & 0xFFFFFFFF  # uint64 products of 32-bit values wrap harmlessly
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    return x ^ (x >> 16)


def seeded_normal_np(n: int, seed: int) -> np.ndarray:
    """``n`` standard-normal float32 samples for ``seed``: the torch sampler's numbers."""
    s = np.array([seed & 0xFFFFFFFF], dtype=np.uint64)
    key = _hash32_np(_hash32_np(s) ^ np.uint64((seed >> 32) & 0xFFFFFFFF))
    counter = np.arange(2 * n, dtype=np.uint64)
    u = (_hash32_np(_hash32_np(counter) ^ key).astype(np.float64) + 0.5) / 4294967296.0
    z = np.sqrt(-2.0 * np.log(u[0::2])) * np.cos(2.0 * math.pi * u[1::2])
    return z.astype(np.float32)
