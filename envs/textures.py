"""Textures as data: a :class:`Texture` says what a surface looks like; :func:`texture_image`
turns it into an RGB array that the scene builder hands to MuJoCo.

Procedural textures are generated in code (seeded, so a variant always looks the same), which keeps
binary assets out of the repository; users may also pass an image file or an array.

Examples:
    >>> tex = Texture(kind="checker", rgb1=(0.3, 0.3, 0.3), rgb2=(0.5, 0.5, 0.5))
    >>> texture_image(tex).shape
    (256, 256, 3)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmil.errors import ConfigError, check_choice

if TYPE_CHECKING:
    import mujoco

TEXTURE_KINDS = ("flat", "checker", "wood", "tiles", "noise", "image")
_SIZE = 256


@dataclass(frozen=True)
class Texture:
    """How a surface looks.

    Attributes:
        kind: ``flat`` (one colour), ``checker``, ``wood`` (grain stripes), ``tiles`` (grouted
            tiles with per-tile shade), ``noise`` (blotchy value noise between two colours) or
            ``image`` (``image`` field below).
        rgb1: main colour in [0, 1].
        rgb2: second colour in [0, 1] (checker squares, grain, grout, noise).
        image: a path to a PNG/JPEG or a uint8 array [H, W, 3]; only for ``kind="image"``.
        repeat: how often the image repeats across the surface (u, v).
        seed: seed of the procedural pattern.

    Examples:
        >>> Texture(kind="image", image="my_carpet.png", repeat=(4, 4)).kind
        'image'
    """

    kind: str = "flat"
    rgb1: tuple[float, float, float] = (0.5, 0.5, 0.5)
    rgb2: tuple[float, float, float] = (0.3, 0.3, 0.3)
    image: str | Path | np.ndarray | None = None
    repeat: tuple[float, float] = (1.0, 1.0)
    seed: int = 0

    def __post_init__(self) -> None:
        check_choice("texture kind", self.kind, TEXTURE_KINDS)
        if (self.kind == "image") != (self.image is not None):
            raise ConfigError(
                f"texture kind {self.kind!r} with image={type(self.image).__name__}: an image "
                "is required for kind 'image' and not allowed for the procedural kinds"
            )
        for name in ("rgb1", "rgb2"):
            rgb = np.asarray(getattr(self, name), dtype=float)
            if rgb.shape != (3,) or rgb.min() < 0 or rgb.max() > 1:
                raise ConfigError(
                    f"texture {name}={getattr(self, name)!r}: need 3 values in [0, 1]"
                )


def _mix(t: np.ndarray, tex: Texture) -> np.ndarray:
    a, b = np.asarray(tex.rgb1), np.asarray(tex.rgb2)
    return (1.0 - t[..., None]) * a + t[..., None] * b


def _value_noise(rng: np.random.Generator, cells: int) -> np.ndarray:
    """Smoothly interpolated random grid, values in [0, 1]."""
    grid = rng.random((cells + 1, cells + 1))
    u = np.linspace(0, cells, _SIZE, endpoint=False)
    i = u.astype(int)
    f = u - i
    f = f * f * (3 - 2 * f)
    rows = grid[i] * (1 - f)[:, None] + grid[i + 1] * f[:, None]
    return rows[:, i] * (1 - f)[None] + rows[:, i + 1] * f[None]


def _procedural(tex: Texture) -> np.ndarray:
    rng = np.random.default_rng(tex.seed)
    y, x = np.mgrid[0:_SIZE, 0:_SIZE] / _SIZE
    if tex.kind == "flat":
        t = np.zeros((_SIZE, _SIZE))
    elif tex.kind == "checker":
        t = ((np.floor(x * 2) + np.floor(y * 2)) % 2).astype(float)
    elif tex.kind == "wood":
        warp = 0.08 * _value_noise(rng, 4)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (14 * (y + warp)) + 3 * _value_noise(rng, 8))
        t = t**3
    elif tex.kind == "tiles":
        n = 4
        shade = rng.random((n, n))[(y * n).astype(int), (x * n).astype(int)]
        grout = (np.minimum((x * n) % 1, (y * n) % 1) < 0.05).astype(float)
        t = np.maximum(0.25 * shade, grout)
    else:  # noise
        t = 0.6 * _value_noise(rng, 6) + 0.4 * _value_noise(rng, 24)
        t = np.clip((t - t.min()) / (np.ptp(t) + 1e-9), 0, 1)
    return _mix(t, tex)


def _load_image(image: str | Path | np.ndarray) -> np.ndarray:
    if isinstance(image, np.ndarray):
        array = image
    else:
        import imageio.v3 as iio

        path = Path(image)
        if not path.is_file():
            raise ConfigError(f"texture image {str(path)!r} does not exist")
        array = iio.imread(path)
    if array.ndim == 2:
        array = np.repeat(array[..., None], 3, axis=2)
    if array.ndim != 3 or array.shape[2] not in (3, 4) or array.dtype != np.uint8:
        raise ConfigError(
            f"texture image of shape {array.shape} and dtype {array.dtype}: need uint8 [H, W, 3]"
        )
    return array[..., :3]


def texture_image(tex: Texture) -> np.ndarray:
    """RGB uint8 [H, W, 3] image of a texture (procedural ones are 256 x 256)."""
    if tex.kind == "image":
        return np.ascontiguousarray(_load_image(tex.image))
    return (np.clip(_procedural(tex), 0, 1) * 255).astype(np.uint8)


def add_material(
    spec: mujoco.MjSpec, name: str, tex: Texture, repeat: tuple[float, float]
) -> mujoco.MjsMaterial:
    """Add ``tex`` to the ``mujoco.MjSpec`` ``spec`` as a 2-D texture and a material of the same
    ``name`` tiled ``repeat`` times (uniformly in world units); returns the ``MjsMaterial``."""
    import mujoco

    image = texture_image(tex)
    texture = spec.add_texture(
        name=name,
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=image.shape[1],
        height=image.shape[0],
        nchannel=3,
    )
    texture.data = np.ascontiguousarray(image[::-1]).tobytes()
    material = spec.add_material(name=name, texrepeat=list(repeat), texuniform=True)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    return material
