"""How perception reads a depth image: by region.

A depth image is (H, W) planar depth [m], 0 = invalid. Perception reads only the regions it
needs (the bone's rectangle while tracking, the cone's block), by 2-D slicing
``depth[v0:v1, u0:u1]``, so an image that computes its pixels when they are read (the
simulator's ``NoisyDepth``) does only that work. Whole-image readers use ``np.asarray``.
"""

from __future__ import annotations

import numpy as np


def as_depth_image(depth_m):
    """``depth_m`` as perception reads it: anything with ``shape`` that reads a region by 2-D
    slicing is used as it is (a numpy array, ``NoisyDepth``); anything else (nested lists)
    goes through ``np.asarray``."""
    if hasattr(depth_m, "shape") and hasattr(depth_m, "__getitem__"):
        return depth_m
    return np.asarray(depth_m)
