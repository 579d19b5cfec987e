"""How a model-resolution view sits inside the user's original image, and maps carried between the two frames.

The model sees each photo resized and then centre-cropped (``"center"``: the image covers the model's window) or
letterboxed (``"pad"``: the whole image fits, bands of grey around it). Both are one axis-aligned affine map of
continuous pixel coordinates (pixel-centre convention, the top-left pixel's centre at (0.5, 0.5)):

    u_model = scale_x * u_original + offset_x,    v_model = scale_y * v_original + offset_y

so ``K_model = A @ K_original`` with ``A = [[scale_x, 0, offset_x], [0, scale_y, offset_y], [0, 0, 1]]``, exactly.
Label maps go back to the original frame by nearest-neighbour lookup (ids are never interpolated); depth by a
bilinear that uses only valid neighbours and falls back to the nearest one across depth edges. Original pixels
the model never saw (outside a centre crop) get 0 = unknown.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .infer_options import CropMode
from .options import get_args

CROP_MODES = get_args(CropMode)
PAD_VALUE = 0.5
"""Letterbox bands are mid-grey: 0 after the model's (x - 0.5) / 0.5 input normalisation."""

DEPTH_EDGE_RATIO = 1.05
"""Neighbouring depths further apart than 5% are an edge: take the nearest one instead of blending them."""


@dataclass
class ImageFrame:
    """One view's model window inside its original image.

    Attributes:
        original_width, original_height: the image as decoded (EXIF orientation applied).
        model_width, model_height: the model's input size.
        mode: "center" (resize to cover, centre crop) or "pad" (resize to fit, letterbox).
        scale_x, scale_y, offset_x, offset_y: u_model = scale * u_original + offset (continuous pixels).
        K_original: [3, 3] pixel intrinsics of the original image.
    """

    original_width: int
    original_height: int
    model_width: int
    model_height: int
    mode: str
    scale_x: float
    scale_y: float
    offset_x: float
    offset_y: float
    K_original: np.ndarray

    # ------------------------------------------------------------------------------------------------ geometry
    @property
    def affine(self) -> np.ndarray:
        """[3, 3] A with (u_model, v_model, 1) = A (u_original, v_original, 1)."""
        return np.array([[self.scale_x, 0.0, self.offset_x], [0.0, self.scale_y, self.offset_y], [0.0, 0.0, 1.0]])

    @property
    def K_model(self) -> np.ndarray:
        """[3, 3] pixel intrinsics of the model view (exactly A @ K_original)."""
        return self.affine @ np.asarray(self.K_original, dtype=np.float64)

    def model_to_original(self, uv: np.ndarray) -> np.ndarray:
        """[..., 2] continuous model pixels -> original pixels."""
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([(uv[..., 0] - self.offset_x) / self.scale_x, (uv[..., 1] - self.offset_y) / self.scale_y], -1)

    def window_in_original(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the part of the original image the model sees, in continuous original pixels."""
        (x0, y0), (x1, y1) = self.model_to_original(np.array([[0.0, 0.0], [self.model_width, self.model_height]]))
        return (max(0.0, x0), max(0.0, y0), min(float(self.original_width), x1), min(float(self.original_height), y1))

    def visible_fraction(self) -> float:
        """Share of the original image's area inside the model window (1.0 for "pad")."""
        x0, y0, x1, y1 = self.window_in_original()
        return max(0.0, x1 - x0) * max(0.0, y1 - y0) / float(self.original_width * self.original_height)

    def image_mask_in_model(self) -> np.ndarray:
        """[h, w] bool: model pixels whose centre shows the original image (False on letterbox bands)."""
        rows, cols = self._model_to_original_centres()
        return (
            (rows[:, None] >= 0)
            & (rows[:, None] < self.original_height)
            & (cols[None, :] >= 0)
            & (cols[None, :] < self.original_width)
        )

    def _model_to_original_centres(self) -> tuple[np.ndarray, np.ndarray]:
        u = (np.arange(self.model_width) + 0.5 - self.offset_x) / self.scale_x
        v = (np.arange(self.model_height) + 0.5 - self.offset_y) / self.scale_y
        return v, u

    # ------------------------------------------------------------------------------------------------ JSON
    def to_json(self) -> dict:
        return {
            "width": self.original_width,
            "height": self.original_height,
            "K_pixels": np.asarray(self.K_original, dtype=np.float64).tolist(),
            "crop": self.mode,
            "scale": [self.scale_x, self.scale_y],
            "offset": [self.offset_x, self.offset_y],
            "visible_fraction": round(self.visible_fraction(), 6),
        }

    @classmethod
    def from_json(cls, d: dict, model_width: int, model_height: int) -> "ImageFrame":
        return cls(
            int(d["width"]),
            int(d["height"]),
            int(model_width),
            int(model_height),
            str(d["crop"]),
            float(d["scale"][0]),
            float(d["scale"][1]),
            float(d["offset"][0]),
            float(d["offset"][1]),
            np.asarray(d["K_pixels"], dtype=np.float64),
        )

    # ------------------------------------------------------------------------------------------------ maps
    def _sample_positions(self, rows: slice | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Continuous model coordinates (v [H'], u [W]) of original pixel centres (rows of ``rows`` only)."""
        r = np.arange(self.original_height)[rows if rows is not None else slice(None)]
        v = self.scale_y * (r + 0.5) + self.offset_y
        u = self.scale_x * (np.arange(self.original_width) + 0.5) + self.offset_x
        return v, u

    def _nearest_indices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Model row / column holding each original row / column centre, and which of them fall inside."""
        v, u = self._sample_positions()
        vi, ui = np.floor(v).astype(np.int64), np.floor(u).astype(np.int64)
        return vi, ui, (vi >= 0) & (vi < self.model_height), (ui >= 0) & (ui < self.model_width)

    def labels_to_original(self, labels: np.ndarray) -> np.ndarray:
        """[h, w] or [h, w, C] model-frame ids, masks or colours -> [H, W(, C)] original frame by nearest
        neighbour (the model pixel containing each original pixel centre); unseen pixels 0."""
        labels = np.asarray(labels)
        self._check_model_shape(labels)
        vi, ui, ok_r, ok_c = self._nearest_indices()
        out = np.zeros((self.original_height, self.original_width) + labels.shape[2:], dtype=labels.dtype)
        r, c = np.nonzero(ok_r)[0], np.nonzero(ok_c)[0]
        if len(r) and len(c):  # the seen part is one rectangle (the map is monotonic): rows, then columns
            out[r[0] : r[-1] + 1, c[0] : c[-1] + 1] = np.take(labels[vi[r]], ui[c], axis=1)
        return out

    def original_to_model(self, values: np.ndarray) -> np.ndarray:
        """[H, W(, C)] original-frame map -> [h, w(, C)] model frame: the original pixel under each model pixel
        centre (nearest; ids and depths are never blended); model pixels outside the image (letterbox bands) 0.

        The inverse of :meth:`labels_to_original` on every model pixel whose centre lies in the image."""
        values = np.asarray(values)
        if values.shape[:2] != (self.original_height, self.original_width):
            raise ValueError(
                f"expected an original-frame map of {self.original_height}x{self.original_width}, "
                f"got {values.shape[0]}x{values.shape[1]}"
            )
        rows, cols = self._model_to_original_centres()
        ri, ci = np.floor(rows).astype(np.int64), np.floor(cols).astype(np.int64)
        ok_r, ok_c = (ri >= 0) & (ri < self.original_height), (ci >= 0) & (ci < self.original_width)
        out = np.zeros((self.model_height, self.model_width) + values.shape[2:], dtype=values.dtype)
        out[np.ix_(ok_r, ok_c)] = values[np.ix_(ri[ok_r], ci[ok_c])]
        return out

    def sampled_in_model(self, labels: np.ndarray) -> np.ndarray:
        """The part of a model-frame map that ``labels_to_original`` reads (rows x columns actually sampled): its
        values are exactly those of the original-frame map (plus 0 where unseen), at model-map cost."""
        vi, ui, ok_r, ok_c = self._nearest_indices()
        return np.asarray(labels)[np.ix_(np.unique(vi[ok_r]), np.unique(ui[ok_c]))]

    def depth_to_original(self, depth: np.ndarray, chunk_rows: int = 512) -> np.ndarray:
        """[h, w] model-frame depth (0 = none) -> [H, W] float32; unseen pixels 0.

        Bilinear over the valid (> 0, finite) neighbours only, renormalised; where those neighbours differ by
        more than ``DEPTH_EDGE_RATIO`` (an occlusion edge) the nearest model pixel is taken instead, so no depth
        floats between a foreground and a background surface.
        """
        d = np.asarray(depth, dtype=np.float32)
        self._check_model_shape(d)
        d = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
        out = np.zeros((self.original_height, self.original_width), dtype=np.float32)
        h, w = self.model_height, self.model_width
        for r0 in range(0, self.original_height, chunk_rows):
            v, u = self._sample_positions(slice(r0, r0 + chunk_rows))
            inside = ((v >= 0) & (v < h))[:, None] & ((u >= 0) & (u < w))[None, :]
            # bilinear neighbours: pixel centres at i + 0.5
            fv, fu = v - 0.5, u - 0.5
            v0, u0 = np.floor(fv).astype(np.int64), np.floor(fu).astype(np.int64)
            av, au = (fv - v0).astype(np.float32), (fu - u0).astype(np.float32)
            rows = [np.clip(v0, 0, h - 1), np.clip(v0 + 1, 0, h - 1)]
            cols = [np.clip(u0, 0, w - 1), np.clip(u0 + 1, 0, w - 1)]
            wr = [1.0 - av, av]
            wc = [1.0 - au, au]
            num = np.zeros((len(v), len(u)), np.float32)
            den = np.zeros_like(num)
            lo = np.full_like(num, np.inf)
            hi = np.zeros_like(num)
            for a in range(2):
                for b in range(2):
                    val = d[np.ix_(rows[a], cols[b])]
                    wt = wr[a][:, None] * wc[b][None, :] * (val > 0)
                    num += wt * val
                    den += wt
                    lo = np.where(val > 0, np.minimum(lo, val), lo)
                    hi = np.maximum(hi, val)
            nearest = d[
                np.ix_(np.clip(np.floor(v).astype(np.int64), 0, h - 1), np.clip(np.floor(u).astype(np.int64), 0, w - 1))
            ]
            with np.errstate(invalid="ignore", divide="ignore"):
                blended = np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)
                edge = hi > lo * DEPTH_EDGE_RATIO
            res = np.where(edge | (nearest <= 0), nearest, blended)
            out[r0 : r0 + len(v)] = np.where(inside, res, 0.0)
        return out

    def image_to_original(self, rgb: np.ndarray) -> np.ndarray:
        """[h, w, C] model-frame image -> [H, W, C] (bilinear); pixels the model never saw are 0."""
        img = np.asarray(rgb)
        self._check_model_shape(img)
        v, u = self._sample_positions()
        map_x = np.broadcast_to((u - 0.5).astype(np.float32)[None, :], (len(v), len(u)))
        map_y = np.broadcast_to((v - 0.5).astype(np.float32)[:, None], (len(v), len(u)))
        out = cv2.remap(
            np.ascontiguousarray(img.astype(np.float32)),
            np.ascontiguousarray(map_x),
            np.ascontiguousarray(map_y),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out = out.reshape(len(v), len(u), *img.shape[2:])
        inside = ((v >= 0) & (v < self.model_height))[:, None] & ((u >= 0) & (u < self.model_width))[None, :]
        out = np.where(inside.reshape(inside.shape + (1,) * (out.ndim - 2)), out, 0)
        return out.astype(img.dtype) if img.dtype.kind == "f" else np.clip(np.round(out), 0, 255).astype(img.dtype)

    def seen_mask(self) -> np.ndarray:
        """[H, W] bool: original pixels inside the model window."""
        v, u = self._sample_positions()
        return ((v >= 0) & (v < self.model_height))[:, None] & ((u >= 0) & (u < self.model_width))[None, :]

    def _check_model_shape(self, a: np.ndarray) -> None:
        if a.shape[:2] != (self.model_height, self.model_width):
            raise ValueError(
                f"map of shape {a.shape[:2]} is not at the model resolution {self.model_height}x{self.model_width}"
            )


def fit_image(
    image: np.ndarray, K: np.ndarray, size: int | tuple[int, int], mode: str = "center"
) -> tuple[np.ndarray, ImageFrame]:
    """Resize + centre-crop (``"center"``) or resize + letterbox (``"pad"``) an image to the model's size.

    Args:
        image: [H, W, 3] float32 in [0, 1].
        K: [3, 3] pixel intrinsics of ``image``.
        size: output side (square) or (width, height).
    Returns:
        ([h, w, 3] float32 model input, the ImageFrame; its ``K_model`` is the output's pixel K, exactly).
    """
    if mode not in CROP_MODES:
        raise ValueError(f"crop mode must be one of {CROP_MODES}, got {mode!r}")
    out_w, out_h = (size, size) if isinstance(size, int) else size
    h, w = image.shape[:2]
    if mode == "center":
        scale = max(out_w / w, out_h / h)
        new_w, new_h = max(out_w, int(round(w * scale))), max(out_h, int(round(h * scale)))
    else:
        scale = min(out_w / w, out_h / h)
        new_w, new_h = min(out_w, max(1, int(round(w * scale)))), min(out_h, max(1, int(round(h * scale))))
    # per-axis scales are exact for the resize (pixel-centre convention: u_new = s * u_old)
    sx, sy = new_w / w, new_h / h
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    resized = image if (new_w, new_h) == (w, h) else cv2.resize(image, (new_w, new_h), interpolation=interp)
    resized = np.clip(resized, 0.0, 1.0)
    if mode == "center":
        left, top = (new_w - out_w) // 2, (new_h - out_h) // 2
        out = resized[top : top + out_h, left : left + out_w]
        ox, oy = -float(left), -float(top)
    else:
        left, top = (out_w - new_w) // 2, (out_h - new_h) // 2
        out = np.full((out_h, out_w) + resized.shape[2:], PAD_VALUE, dtype=resized.dtype)
        out[top : top + new_h, left : left + new_w] = resized
        ox, oy = float(left), float(top)
    frame = ImageFrame(w, h, out_w, out_h, mode, sx, sy, ox, oy, np.asarray(K, dtype=np.float64).copy())
    return np.ascontiguousarray(out), frame
