"""What the cameras do to the rendered views: the v1 per-view jitter and the v2 camera model.

v2 models one camera design used twice: exposure gain, white balance, black level, gamma, lens
vignetting, blur and JPEG are drawn once and shared by both views; only small per-view differences
(``asymmetry`` scales them) and independent sensor noise separate the two.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from .channels import scaled


def photometric_jitter_v1(rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
    """Per-view camera differences of v1: gain per channel, gamma, offset and sensor noise."""
    gain = rng.uniform(0.8, 1.2) * rng.uniform(0.95, 1.05, 3)
    out = np.clip(image * gain.astype(np.float32) + np.float32(rng.uniform(-0.03, 0.03)), 0, 1)
    out = out ** np.float32(rng.uniform(0.85, 1.15))
    # Uniform noise of the drawn standard deviation: as good as Gaussian here and 8× cheaper to draw.
    sigma = np.float32(rng.uniform(0, 0.01) * np.sqrt(12))
    out += (rng.random(out.shape, dtype=np.float32) - np.float32(0.5)) * sigma
    return np.clip(out, 0, 1)


@dataclass(frozen=True)
class Camera:
    """One view's camera: colour gains (exposure × white balance), black level, gamma, vignetting
    strength (relative fall-off at the frame corners), blur sigma (px), sensor noise sigma and JPEG
    quality (0: none)."""

    gains: np.ndarray
    black_level: float
    gamma: float
    vignetting: float
    blur_sigma: float
    noise_sigma: float
    jpeg_quality: int

    def capture(self, rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
        """The float32 ``[H, W, 3]`` image in [0, 1] this camera records of ``image``."""
        out = image
        if self.blur_sigma > 0:
            out = cv2.GaussianBlur(out, (0, 0), self.blur_sigma)
        falloff = scaled(self.gains.astype(np.float32), _vignetting(*image.shape[:2], self.vignetting))
        # In the image's layout (channels last): a product of differently laid out arrays is slower.
        out = out * np.ascontiguousarray(falloff)
        out = np.clip(out + np.float32(self.black_level), 0, 1) ** np.float32(self.gamma)
        # Uniform noise of the drawn standard deviation: as good as Gaussian here and 8× cheaper to draw.
        noise = rng.random(out.shape, dtype=np.float32) - np.float32(0.5)
        out += noise * np.float32(self.noise_sigma * np.sqrt(12))
        out = np.clip(out, 0, 1)
        return _jpeg(out, self.jpeg_quality) if self.jpeg_quality else out


def _vignetting(height: int, width: int, strength: float) -> np.ndarray:
    """Multiplicative fall-off ``1 − strength·r²`` with ``r = 1`` at the frame corners."""
    ys = (np.arange(height, dtype=np.float32) - (height - 1) / 2) / (height / 2)
    xs = (np.arange(width, dtype=np.float32) - (width - 1) / 2) / (width / 2)
    return 1 - np.float32(strength / 2) * (ys[:, None] ** 2 + xs[None, :] ** 2)


def _jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """Round-trip through JPEG at ``quality``."""
    bgr = np.ascontiguousarray((image[..., ::-1] * 255 + 0.5).astype(np.uint8))
    # Full-resolution chroma: 4:2:0 smears colour over 2×2 blocks, far more than a camera's own JPEG.
    options = (cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
               cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444)
    _, encoded = cv2.imencode(".jpg", bgr, options)
    return cv2.imdecode(encoded, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255


def shared_camera(rng: np.random.Generator) -> Camera:
    """The camera design both views share (exposure, white balance, gamma, lens, compression)."""
    gains = rng.uniform(0.8, 1.2) * rng.uniform(0.9, 1.1, 3)
    return Camera(
        gains=gains,
        black_level=float(rng.uniform(-0.02, 0.02)),
        gamma=float(np.exp(rng.uniform(np.log(0.8), np.log(1.25)))),
        vignetting=float(rng.uniform(0, 0.1)),
        blur_sigma=float(rng.uniform(0.3, 0.7)) if rng.random() < 0.3 else 0.0,
        noise_sigma=float(rng.uniform(0.001, 0.005)),
        jpeg_quality=int(rng.integers(95, 100)) if rng.random() < 0.1 else 0,
    )


def perturbed(rng: np.random.Generator, camera: Camera, asymmetry: float) -> Camera:
    """``camera`` with small per-view differences: at ``asymmetry = 1`` up to ±1.5 % exposure,
    ±0.5 % white balance, ±1 % gamma, ±0.3 % black level and ±0.02 vignetting (multiples scale
    them; 10–15 roughly matches v1's independent per-view jitter)."""
    exposure = 1 + asymmetry * rng.uniform(-0.015, 0.015)
    gains = camera.gains * exposure * (1 + asymmetry * rng.uniform(-0.005, 0.005, 3))
    return replace(
        camera,
        gains=gains,
        black_level=camera.black_level + asymmetry * float(rng.uniform(-0.003, 0.003)),
        gamma=camera.gamma * (1 + asymmetry * float(rng.uniform(-0.01, 0.01))),
        vignetting=float(np.clip(camera.vignetting + asymmetry * rng.uniform(-0.02, 0.02), 0, 0.9)),
    )


def capture_pair(rng: np.random.Generator, left: np.ndarray, right: np.ndarray,
                 asymmetry: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Both rendered views through one shared camera design, each with its own small differences
    (scaled by ``asymmetry``; 0 = identical cameras up to sensor noise) and noise."""
    if asymmetry < 0:
        raise ValueError(f"asymmetry must be >= 0, got {asymmetry}")
    camera = shared_camera(rng)
    return tuple(perturbed(rng, camera, asymmetry).capture(rng, view) for view in (left, right))
