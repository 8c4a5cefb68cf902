"""Random scenes and stereo pairs from either generator: ``"v2"`` (default) or the original ``"v1"``."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .camera import capture_pair, photometric_jitter_v1
from .driving import random_driving_scene
from .layout import random_scene_v2
from .layout_v1 import random_scene_v1
from .patterns import make_texture_v2
from .patterns_v1 import make_texture_v1
from .photo_textures import photo_bank
from .scene import StereoScene
from .texture import TEXTURE_SIZE

GENERATORS = ("v1", "v2")
# The v2 scene layouts: floating clutter over a background, or a street seen from a car.
LAYOUTS = ("clutter", "driving")


def _check_generator(generator: str) -> None:
    if generator not in GENERATORS:
        raise ValueError(f"generator must be one of {GENERATORS}, got {generator!r}")


def make_texture(rng: np.random.Generator, size: int = TEXTURE_SIZE, low_texture_p: float | None = None,
                 generator: str = "v2") -> np.ndarray:
    """A random ``size``×``size``×3 float32 texture in [0, 1] of ``generator``'s bank.

    ``low_texture_p``: the probability of a low-texture pattern (gradient or flat). None: v2's small
    default, or v1's original mix (half photos, half five procedural patterns of which two are low
    texture).
    """
    _check_generator(generator)
    make = make_texture_v1 if generator == "v1" else make_texture_v2
    return make(rng, size, low_texture_p)


def random_scene(
    rng: np.random.Generator,
    size: tuple[int, int],
    max_disp: float = 192,
    n_objects: tuple[int, int] | None = None,
    n_thin: tuple[int, int] | None = None,
    low_texture_p: float | None = None,
    generator: str = "v2",
    layout: str = "clutter",
    see_through_p: float = 0.0,
    reflection_p: float = 0.0,
    furniture_p: float = 0.0,
    photo_p: float = 0.0,
    photo_dir: str | None = None,
    photo_exclude: Sequence[str] = (),
    lattice_p: float = 0.0,
) -> StereoScene:
    """A random scene of ``size`` (H, W) with disparities below ``max_disp`` (and 0.6·W).

    ``n_objects`` / ``n_thin``: inclusive ranges of the numbers of objects and thin structures
    (None: the generator's default, v2 (10, 60) and (1, 6), v1 (3, 8) and (0, 3); for the driving
    layout the vehicles (2, 10) and poles (3, 12)); ``low_texture_p`` see :func:`make_texture`.
    ``generator="v1"`` reproduces the original scenes. ``layout``: v2's ``"clutter"`` or
    ``"driving"`` (a street seen from a car, :mod:`.driving`). ``see_through_p`` (driving layout):
    the probability that a vehicle's windows show what is behind them, as real car glass does;
    ``reflection_p`` (driving layout): that its glass and paint mirror a world behind them;
    ``furniture_p`` (driving layout): that a sidewalk has street furniture (bollards, railings, people);
    ``photo_p`` (driving layout): that a surface (not the sky) carries the detail of a photograph, one
    of the images in ``photo_dir`` whose file stem is not in ``photo_exclude`` (None: scikit-image's
    bundled photographs; :mod:`.photo_textures`). ``lattice_p`` (v2 clutter): that an object is a
    lattice, a wheel or a grating with the background showing between its bars (:mod:`.layout`).
    """
    _check_generator(generator)
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if generator == "v1" and layout != "clutter":
        raise ValueError("layout is an option of generator='v2' (v1 has only its original clutter)")
    for name, value, what in (("see_through_p", see_through_p, "the windows of its vehicles"),
                              ("reflection_p", reflection_p, "the glass and paint of its vehicles"),
                              ("furniture_p", furniture_p, "the furniture of its sidewalks"),
                              ("photo_p", photo_p, "photographs on its surfaces")):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if value and layout != "driving":
            raise ValueError(f"{name} is an option of layout='driving' ({what})")
    if not 0.0 <= lattice_p <= 1.0:
        raise ValueError(f"lattice_p must be a probability in [0, 1], got {lattice_p!r}")
    if lattice_p and (generator != "v2" or layout != "clutter"):
        raise ValueError("lattice_p is an option of generator='v2' with layout='clutter' (wheels and gratings "
                         "among its objects)")
    if photo_dir is not None and not photo_p:
        raise ValueError("photo_dir needs photo_p > 0 (the probability that a surface carries a photograph)")
    counts = {key: value for key, value in (("n_objects", n_objects), ("n_thin", n_thin)) if value is not None}
    if layout == "driving":
        return random_driving_scene(rng, size, max_disp, low_texture_p=low_texture_p, see_through_p=see_through_p,
                                    reflection_p=reflection_p, furniture_p=furniture_p, photo_p=photo_p,
                                    photos=photo_bank(photo_dir, photo_exclude) if photo_p else None,
                                    **counts)
    if generator == "v1":
        return random_scene_v1(rng, size, max_disp, low_texture_p=low_texture_p, **counts)
    return random_scene_v2(rng, size, max_disp, low_texture_p=low_texture_p, lattice_p=lattice_p, **counts)


def generate_pair(
    rng: np.random.Generator,
    size: tuple[int, int],
    max_disp: float = 192,
    photometric: bool = True,
    generator: str = "v2",
    asymmetry: float = 1.0,
    **scene_kwargs: Any,
) -> dict[str, Any]:
    """Render one random stereo pair.

    Returns ``left``/``right`` (float32 ``[H, W, 3]`` in [0, 1]), ``disparity`` (exact float32 left
    disparity), ``occlusion`` (bool, left pixels not visible in the right view, out of frame
    included) and the ``scene`` (to sample the continuous views). ``scene_kwargs`` go to
    :func:`random_scene`.

    ``photometric``: v2 passes both views through one shared camera (gain, white balance, gamma,
    vignetting, blur, JPEG) with small per-view differences scaled by ``asymmetry`` and independent
    sensor noise (:func:`~.camera.capture_pair`); v1 applies its independent per-view
    gain/gamma/noise (``asymmetry`` is a v2 option).
    """
    _check_generator(generator)
    if generator == "v1" and asymmetry != 1.0:
        raise ValueError("asymmetry is an option of generator='v2' (v1 jitters each view independently)")
    scene = random_scene(rng, size, max_disp, generator=generator, **scene_kwargs)
    left, disparity, left_layer = scene.render("left")
    right, _, _ = scene.render("right")
    if photometric and generator == "v1":
        left, right = photometric_jitter_v1(rng, left), photometric_jitter_v1(rng, right)
    elif photometric:
        left, right = capture_pair(rng, left, right, asymmetry)
    return {
        "left": left,
        "right": right,
        "disparity": disparity.astype(np.float32),
        "occlusion": scene.occlusion(disparity, left_layer),
        "scene": scene,
    }
