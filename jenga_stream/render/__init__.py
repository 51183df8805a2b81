"""Rendering: pyrender over headless EGL for colour/depth/labels, numpy rasters for masks.

Importing this package selects the EGL platform (unless the caller chose one)
and restores ``np.infty`` that pyrender 0.1.45 still uses under numpy 2.
"""

import os

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
if not hasattr(np, "infty"):
    np.infty = np.inf  # type: ignore[attr-defined]  # noqa: NPY201
