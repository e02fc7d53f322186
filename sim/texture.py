"""Seeded blob-speckle textures for the phantom, so optical flow has something to track."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

#: (dark, light) RGB tissue colours per texture style.
PALETTES: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "silicone": ((150, 40, 45), (235, 160, 150)),
    "exvivo": ((90, 20, 25), (200, 110, 95)),
}


def speckle_texture(seed: int, *, size: int = 256, blob_px: float = 3.0, style: str = "silicone") -> np.ndarray:
    """A periodic blurred-noise field through a soft threshold, shape (size, size, 3) uint8 RGB."""
    if style not in PALETTES:
        raise ValueError(f"texture style must be one of {sorted(PALETTES)}, got {style!r}")
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((size, size))
    # periodic Gaussian blur in the Fourier domain keeps the texture tileable
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    kernel = np.exp(-2 * (np.pi * blob_px) ** 2 * (fx**2 + fy**2))
    field = np.real(np.fft.ifft2(np.fft.fft2(noise) * kernel))
    field = (field - field.mean()) / (field.std() + 1e-12)
    level = 1.0 / (1.0 + np.exp(-3.0 * field))  # soft threshold
    dark, light = (np.array(c, dtype=float) for c in PALETTES[style])
    rgb = dark[None, None, :] + level[..., None] * (light - dark)[None, None, :]
    return np.clip(rgb, 0, 255).astype(np.uint8)


def png_bytes(rgb: np.ndarray) -> bytes:
    """Encode an RGB array as PNG bytes (for MuJoCo's in-memory assets)."""
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()
