"""Real photographs bundled in the scikit-image wheel, and per-surface materials.

Only images inside the wheel are used (no network). Every surface gets its own crop,
flip, rotation, scale and tint: a texture repeated on two surfaces gives a feature
matcher two equally good 3D answers, which is a failure we must not bake into the data.
Photos additionally prefer crops that overlap earlier crops of the same image least.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .raycast import Atlas


@dataclass(frozen=True)
class TextureSource:
    """One bundled image and where it comes from."""

    name: str
    """``skimage.data`` function name."""
    tileable: bool
    """Seamless texture (walls, floors) rather than a photo (posters, furniture)."""
    licence: str
    """Licence as stated in the scikit-image docstring."""
    credit: str
    """Author or origin."""
    max_side: int
    """Downsampling target in pixels (keeps texel density near the pixel density)."""


SOURCES: tuple[TextureSource, ...] = (
    TextureSource("brick", True, "CC0", "cc0textures.com Bricks25", 256),
    TextureSource("gravel", True, "CC0", "cc0textures.com Gravel04", 256),
    TextureSource("grass", True, "CC0", "linolafett (DeviantArt, Grass-01)", 256),
    TextureSource("coffee", False, "CC0", "Rachel Michetti (Pikolo Espresso Bar)", 600),
    TextureSource("chelsea", False, "CC0", "Stefan van der Walt", 451),
    TextureSource("astronaut", False, "public domain", "NASA Great Images", 512),
    TextureSource("rocket", False, "public domain", "SpaceX", 640),
    TextureSource("hubble_deep_field", False, "public domain", "NASA HubbleSite", 800),
    TextureSource("camera", False, "CC0", "Lav Varshney", 512),
    TextureSource(
        "immunohistochemistry", False, "no known copyright restrictions", "CMMI", 512
    ),
    TextureSource("retina", False, "CC0", "Mikael Haggstrom (Wikimedia)", 800),
    TextureSource(
        "coins", False, "no known copyright restrictions", "Brooklyn Museum", 384
    ),
)
"""Every image the generator may use; recorded in meta.json as attributions."""

TILEABLE = tuple(i for i, s in enumerate(SOURCES) if s.tileable)
PHOTOS = tuple(i for i, s in enumerate(SOURCES) if not s.tileable)


def attributions() -> list[dict[str, str]]:
    """The licence record written to meta.json."""
    return [
        {"image": f"skimage.data.{s.name}", "licence": s.licence, "credit": s.credit}
        for s in SOURCES
    ]


def _load(src: TextureSource) -> np.ndarray:
    """Linear-light float32 RGB (h, w, 3), downsampled to ``max_side``."""
    import skimage.data
    from skimage.transform import resize

    img = np.asarray(getattr(skimage.data, src.name)())
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3].astype(np.float32) / 255.0
    scale = src.max_side / max(img.shape[:2])
    if scale < 1.0:
        shape = (round(img.shape[0] * scale), round(img.shape[1] * scale))
        img = resize(img, shape, anti_aliasing=True).astype(np.float32)
    return np.ascontiguousarray(img**2.2)


@functools.cache
def load_atlas() -> Atlas:
    """All :data:`SOURCES` in one flat texel array, in the same order (loaded once
    per process and read-only, so scenes can share it)."""
    images = [_load(s) for s in SOURCES]
    sizes = np.array([im.shape[0] * im.shape[1] for im in images], np.int64)
    atlas = Atlas(
        texels=np.concatenate([im.reshape(-1, 3) for im in images]),
        offset=np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64),
        width=np.array([im.shape[1] for im in images], np.int64),
        height=np.array([im.shape[0] for im in images], np.int64),
    )
    for a in (atlas.texels, atlas.offset, atlas.width, atlas.height):
        a.flags.writeable = False
    return atlas


@dataclass(frozen=True)
class Material:
    """One surface's appearance, in :class:`~.raycast.Materials` terms."""

    source: tuple[int, int]
    uv_to_px: np.ndarray
    """(2, 2, 3): per layer, (a, b, 1) -> texel (x, y)."""
    mix: float
    tint: tuple[float, float, float]


def _affine(size_m, px_per_m, angle, flip, offset, swap=False) -> np.ndarray:
    """(2, 3) map from quad coordinates (a, b) in [0, 1] to texel (x, y): scale to
    metres, mirror, rotate, scale to texels, shift. ``b`` runs up, texel y down."""
    lu, lv = size_m
    S = np.diag([lu * (-1.0 if flip else 1.0), -lv]) * px_per_m
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    M = R @ S
    if swap:
        M = M[::-1]
    return np.concatenate([M, np.asarray(offset, float)[:, None]], axis=1)


class MaterialMaker:
    """Draws a unique material for every surface of one scene."""

    def __init__(self, atlas: Atlas, rng: np.random.Generator):
        self.atlas = atlas
        self.rng = rng
        self.used: dict[int, list[np.ndarray]] = {}

    def plain(self, lo: float = 0.45, hi: float = 0.85) -> Material:
        """A painted, untextured surface."""
        return Material((-1, -1), np.zeros((2, 2, 3)), 0.0, self._tint(lo, hi, 0.12))

    def tiled(
        self, size_m: tuple[float, float], lo: float = 0.35, hi: float = 0.8
    ) -> Material:
        """Two tileable photo-textures at incommensurate periods, randomly rotated:
        the blend repeats far less often than either texture."""
        rng = self.rng
        layers = rng.choice(TILEABLE, size=2, replace=False)
        maps = []
        for k, s in enumerate(layers):
            w = self.atlas.width[s]
            period = rng.uniform(0.6, 1.5) if k == 0 else rng.uniform(0.25, 0.55)
            # Brick courses are vertical in the file: swap axes to lay them
            # horizontally, and turn only by half turns.
            swap = SOURCES[s].name == "brick"
            quarter = rng.integers(4) * (2 if swap else 1)
            angle = quarter * np.pi / 2 + rng.normal(0, 0.02)
            off = rng.uniform(0, w, 2)
            maps.append(
                _affine(size_m, w / period, angle, rng.random() < 0.5, off, swap)
            )
        mix = float(rng.uniform(0.2, 0.45))
        return Material(
            (int(layers[0]), int(layers[1])), np.stack(maps), mix, self._tint(lo, hi)
        )

    def photo(
        self, size_m: tuple[float, float], lo: float = 0.6, hi: float = 1.0
    ) -> Material:
        """A crop of the least used photo big enough for the face, turned in
        90-degree steps and flipped at random; of a few random crops, the one
        overlapping earlier crops of that photo least."""
        rng = self.rng
        quarter = int(rng.integers(4))
        lu, lv = size_m
        cu, cv = (lv, lu) if quarter % 2 else (lu, lv)  # crop extent in image axes
        # Prefer photos big enough for this face and least used so far.
        W = self.atlas.width[list(PHOTOS)].astype(float)
        H = self.atlas.height[list(PHOTOS)].astype(float)
        fits = np.minimum(0.95 * W / cu, 0.95 * H / cv)
        used = np.array([sum(_area(b) for b in self.used.get(s, [])) for s in PHOTOS])
        score = used / (W * H) - 2.0 * (fits >= 160) + rng.uniform(0, 0.3, len(PHOTOS))
        k = int(np.argmin(score))
        s = PHOTOS[k]
        W, H = int(W[k]), int(H[k])
        dens = min(rng.uniform(200, 400), fits[k])
        w, h = cu * dens, cv * dens
        best, best_overlap = None, np.inf
        for _ in range(8):
            x0, y0 = rng.uniform(0, W - w), rng.uniform(0, H - h)
            box = np.array([x0, y0, x0 + w, y0 + h])
            ov = sum(_overlap(box, b) for b in self.used.get(s, []))
            if ov < best_overlap:
                best, best_overlap = box, ov
        self.used.setdefault(s, []).append(best)
        # Map the quad's unit square onto the crop, rotated by quarter * 90 degrees.
        corners = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)  # (a,b) of crop
        corners = np.roll(corners, quarter, axis=0)
        if rng.random() < 0.5:
            corners = corners[[1, 0, 3, 2]]
        x0, y0, x1, y1 = best
        px = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])  # texel corners
        # Solve the affine (a, b, 1) -> (x, y) from three corner pairs.
        A = np.c_[corners[:3], np.ones(3)]
        M = np.linalg.solve(A, px[:3]).T
        maps = np.stack([M, np.zeros((2, 3))])
        return Material((s, -1), maps, 0.0, self._tint(lo, hi, 0.08))

    def _tint(self, lo: float, hi: float, chroma: float = 0.25) -> tuple:
        rng = self.rng
        base = rng.uniform(lo, hi)
        t = base * (1.0 + rng.uniform(-chroma, chroma, 3))
        return tuple(float(x) for x in np.clip(t, 0.02, 1.2))


def _area(b: np.ndarray) -> float:
    return float((b[2] - b[0]) * (b[3] - b[1]))


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(w, 0.0) * max(h, 0.0)
