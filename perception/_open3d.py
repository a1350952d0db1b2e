"""Open3D for perception, imported safely (see :mod:`sim._open3d`)."""

from sim._open3d import o3d

__all__ = ["o3d"]
