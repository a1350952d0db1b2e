"""Import Open3D safely.

open3d's wheel needs ``libusb-1.0.so.0`` at import time, which minimal machines (CI, containers)
lack. The ``libusb-package`` wheel ships that library; loading it with ctypes first satisfies the
dynamic linker, so nothing has to be installed system-wide. Open3D is imported lazily through
:func:`o3d` (registration uses it; the scene uses its quadric decimation for render meshes).
"""

from __future__ import annotations

import ctypes
import functools


@functools.cache
def o3d():
    """The ``open3d`` module, with libusb preloaded and Open3D's own RNG untouched."""
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path is not None:
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except (ImportError, OSError):  # pragma: no cover - the system may have libusb itself
        pass
    import open3d

    open3d.utility.set_verbosity_level(open3d.utility.VerbosityLevel.Error)
    return open3d
