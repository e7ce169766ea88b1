"""Image -> network transform, identical to the Rust ``transform`` module.

Pixel coordinates have their origin at the centre of the top-left pixel, so a
pixel (column c, row r) covers [c - 1/2, c + 1/2] x [r - 1/2, r + 1/2].  A
source image of size (Ws, Hs) is resized to a content box (cw, ch) and pasted
at offset (ox, oy) into the network canvas (Wn, Hn):

* ``stretch``:   cw = Wn, ch = Hn, ox = oy = 0;
* ``letterbox``: s = min(Wn/Ws, Hn/Hs), cw = round(s Ws), ch = round(s Hs)
  (round half away from zero, like Rust's ``f64::round``),
  ox = (Wn - cw) // 2, oy = (Hn - ch) // 2, padding value 0.

With per-axis scales sx = cw/Ws, sy = ch/Hs a source point maps to

    x_n = sx (x_s + 0.5) + ox - 0.5,    y_n = sy (y_s + 0.5) + oy - 0.5,

and a covariance to Sigma_n = S Sigma_s S with S = diag(sx, sy).
"""

import math
from dataclasses import dataclass

import numpy as np
from PIL import Image

MODES = ("stretch", "letterbox")


def round_half_away(x: float) -> int:
    """Rust ``f64::round`` for non-negative x (Python's round() is banker's)."""
    return int(math.floor(x + 0.5))


@dataclass(frozen=True)
class NetTransform:
    src_w: int
    src_h: int
    net_w: int
    net_h: int
    mode: str = "letterbox"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"resize mode must be one of {MODES}, got {self.mode!r}")

    @property
    def content_size(self) -> tuple[int, int]:
        if self.mode == "stretch":
            return self.net_w, self.net_h
        s = min(self.net_w / self.src_w, self.net_h / self.src_h)
        return round_half_away(s * self.src_w), round_half_away(s * self.src_h)

    @property
    def offset(self) -> tuple[int, int]:
        cw, ch = self.content_size
        return (self.net_w - cw) // 2, (self.net_h - ch) // 2

    @property
    def scale(self) -> tuple[float, float]:
        cw, ch = self.content_size
        return cw / self.src_w, ch / self.src_h

    def content_affine(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) with p_c = A p_s + b from source to content-box pixels."""
        sx, sy = self.scale
        return np.diag([sx, sy]), np.array([0.5 * sx - 0.5, 0.5 * sy - 0.5])

    def affine(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) with p_n = A p_s + b from source to network pixels."""
        a, b = self.content_affine()
        return a, b + np.array(self.offset, dtype=np.float64)

    # --- images ---------------------------------------------------------------

    def resize_content(self, img: Image.Image) -> Image.Image:
        """Bilinear resize of the whole source image to the content box."""
        if img.size != (self.src_w, self.src_h):
            raise ValueError(f"image size {img.size} != transform source {(self.src_w, self.src_h)}")
        return img.resize(self.content_size, Image.BILINEAR)

    def paste(self, content: np.ndarray) -> np.ndarray:
        """Place a content array [ch, cw, ...] into a zero canvas [Hn, Wn, ...]."""
        cw, ch = self.content_size
        if content.shape[:2] != (ch, cw):
            raise ValueError(f"content shape {content.shape[:2]} != {(ch, cw)}")
        ox, oy = self.offset
        canvas = np.zeros((self.net_h, self.net_w) + content.shape[2:], dtype=content.dtype)
        canvas[oy : oy + ch, ox : ox + cw] = content
        return canvas

    def apply_to_image(self, img: Image.Image) -> Image.Image:
        """The network input image (same PIL mode), padding value 0."""
        return Image.fromarray(self.paste(np.asarray(self.resize_content(img))))

    # --- Gaussians --------------------------------------------------------------

    def gaussian_to_net(self, mu, sigma) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.affine()
        mu = np.asarray(mu, dtype=np.float64)
        return a @ mu + b, a @ np.asarray(sigma, dtype=np.float64) @ a.T

    def gaussian_to_source(self, mu, sigma) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.affine()
        a_inv = np.linalg.inv(a)
        mu = np.asarray(mu, dtype=np.float64)
        return a_inv @ (mu - b), a_inv @ np.asarray(sigma, dtype=np.float64) @ a_inv.T
