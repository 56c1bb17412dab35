"""Raster image files, read in one place for every stage: scans and photographs (measure/), DEMs and
albedo maps (scenes/terrain.py).

TIFF goes through tifffile, which keeps 16/32-bit and float samples and the GeoTIFF tags a DEM needs
(ModelPixelScale, ModelTiepoint, GDAL_NODATA); PNG, JPEG and the other formats through OpenCV.
Colour comes back in RGB(A) order whichever library read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Raster", "read_raster"]


@dataclass(frozen=True)
class Raster:
    """The samples, (H, W) or (H, W, C) in RGB(A) order, and the GeoTIFF tags found (name -> value)."""

    data: np.ndarray
    tags: dict = field(default_factory=dict)


def read_raster(path: str | Path) -> Raster:
    """Read an image file. Raises ``ValueError`` when it is not a readable image."""
    p = Path(path)
    if p.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        try:
            with tifffile.TiffFile(p) as tf:
                page = tf.pages[0]
                tags = {name: page.tags[name].value for name in ("ModelPixelScaleTag", "ModelTiepointTag", "GDAL_NODATA")
                        if name in page.tags}
                data = page.asarray()
        except (OSError, ValueError, tifffile.TiffFileError) as exc:
            raise ValueError(f"not a readable TIFF file ({exc})") from None
        return Raster(np.asarray(data), tags)
    import cv2

    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError("not a readable image (expected FITS, TIFF, PNG or JPEG)")
    if raw.ndim == 3 and raw.shape[2] in (3, 4):
        raw = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB if raw.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    return Raster(raw)
