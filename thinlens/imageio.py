"""Image I/O: linear float images as numpy (H, W, C) float32.

- EXR through OpenEXR: linear, as stored. Channels ``RGB``/``RGBA`` (grouped or
  as ``R``, ``G``, ``B``[, ``A``]) or a single luminance channel ``Y``.
- PNG/JPEG through matplotlib: 8-bit sRGB decoded to linear with the sRGB
  transfer curve (an alpha channel is dropped).
- :func:`write_exr` stores the lens parameters and run settings as header
  attributes (``thinlens_focus_dist``, ...), writes a temporary file beside the
  target and renames it, so an interrupted run never leaves a partial file.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

META_PREFIX = "thinlens_"


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def read_image(path) -> np.ndarray:
    """Read an image as linear float32 (H, W, C). Raises ValueError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"image {str(path)!r}: no such file")
    ext = path.suffix.lower()
    try:
        if ext == ".exr":
            img = _read_exr(path)
        elif ext in (".png", ".jpg", ".jpeg"):
            import matplotlib.image as mpimg
            raw = mpimg.imread(path)
            if raw.dtype == np.uint8:
                raw = raw.astype(np.float64) / 255.0
            if raw.ndim == 2:
                raw = raw[..., None]
            img = srgb_to_linear(raw[..., :3] if raw.shape[-1] >= 3 else raw)
        else:
            raise ValueError(f"unsupported extension {ext!r} (expected .exr, .png, .jpg)")
    except ValueError as e:
        raise ValueError(f"image {str(path)!r}: {e}") from None
    except Exception as e:  # corrupt files from the decoders
        raise ValueError(f"image {str(path)!r}: cannot be read ({type(e).__name__}: {e})") from None
    return np.ascontiguousarray(img, dtype=np.float32)


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR
    with OpenEXR.File(str(path)) as f:
        ch = {k: np.asarray(v.pixels) for k, v in f.channels().items()}
    for group in ("RGB", "RGBA"):
        if group in ch:
            return ch[group][..., :3]
    if all(c in ch for c in "RGB"):
        return np.stack([ch[c] for c in "RGB"], axis=-1)
    if "Y" in ch:
        return ch["Y"][..., None]
    if len(ch) == 1:
        v = next(iter(ch.values()))
        return v if v.ndim == 3 else v[..., None]
    raise ValueError(f"no RGB or Y channels (found {', '.join(sorted(ch))})")


def read_metadata(path) -> dict:
    """The ``thinlens_*`` header attributes of an EXR file, without the prefix."""
    import OpenEXR
    with OpenEXR.File(str(path), header_only=True) as f:  # the header lives as long as the file
        return {k[len(META_PREFIX):]: v for k, v in f.header().items() if k.startswith(META_PREFIX)}


def write_exr(path, image: np.ndarray, metadata: dict | None = None) -> Path:
    """Write a float32 (H, W, C) image as EXR (C = 1, 3 or 4), atomically.

    ``metadata`` values (numbers or strings) become header attributes
    ``thinlens_<key>``; the package version is always added.
    """
    import OpenEXR
    from . import __version__
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[-1] not in (1, 3, 4):
        raise ValueError(f"image: expected shape (H, W, 1|3|4), got {img.shape}")
    channels = {"Y": img[..., 0]} if img.shape[-1] == 1 else {"RGBA"[: img.shape[-1]]: img}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              META_PREFIX + "version": __version__}
    for k, v in (metadata or {}).items():
        if v is None:
            continue
        if isinstance(v, (bool, np.bool_)):
            v = int(v)
        if isinstance(v, (np.floating, np.integer)):
            v = v.item()
        if not isinstance(v, (int, float, str)):
            v = str(v)
        header[META_PREFIX + str(k)] = v
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part.exr", dir=path.parent or ".")
    os.close(fd)
    try:
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def write_png(path, image: np.ndarray) -> Path:
    """Write a linear image as 8-bit sRGB PNG, atomically."""
    import matplotlib.image as mpimg
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3 and img.shape[-1] == 1:
        img = np.repeat(img, 3, axis=-1)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part.png", dir=path.parent or ".")
    os.close(fd)
    try:
        mpimg.imsave(tmp, linear_to_srgb(img[..., :3]).astype(np.float32), format="png")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
