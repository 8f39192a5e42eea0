"""Tool segmentation back-ends behind one interface: `make_segmenter(backend, ...)` -> an object
with `segment(image_bgr, side="left", pair_index=0, prior=None) -> (H, W) uint8 0/255 mask`
(rectified pixels). `prior`: an (H, W) uint8 mask of where the tool should be, the silhouette of
the observed pose rendered by the caller (occluders ignored); the tool lies within
`prior_dilate_px` of it (the hand-eye error in pixels).

- `hsv` (default, no model): the instrument is grey (dark shaft, light metal), low in saturation.
  The colour model (dvrkds.vision.colour): pixels whose saturation is at most a per-image Otsu
  threshold clamped to [`sat_min`, `sat_max`] and whose chroma is at most `pixel_chroma_max`; when that takes most of the image border, the
  background is white or grey and the tool is the grey pixels that differ in brightness from it,
  the vignette included in the background, their holes filled (`grey_bg_*`); an opening and a
  closing (elliptic kernels); components smaller than
  `min_area_px` go, and without a prior so do look-alikes measured on real frames: specular
  highlights (`specular_v`), suture thread (`min_width_px`), pale tissue (`comp_chroma_max`) and
  the endoscope's dark corners (`vignette_ratio`);
  last the edges are grown to the 50 % chroma edge (`edge_chroma`, `edge_px`). With a prior
  (dvrkds.vision.prior) it is first moved, by up to `prior_max_shift_px`, to where it best matches
  the colour mask (the hand-eye error is mostly a shift); then only what lies within
  `prior_dilate_px` of the moved prior stays, minus the colours of
  the background around it (per-image (S, V) models inside and outside the prior,
  `prior_bg_ratio`), in components that lie at least `prior_min_overlap` inside the prior itself:
  another instrument, a retractor or a grey object elsewhere is not taken for the tool.
- `sam2`: SAM 2 (`sam2` package) with the checkpoint given in params (`segment.sam2_checkpoint`),
  prompted with the prior's box grown by `prior_dilate_px`, or without a prior the hsv mask's box;
  a clear InputError when the package or the checkpoint is missing.
- `files`: masks read from `masks_dir/<trajectory>/<side>/<pair_index:06d>.png` (any 8-bit image;
  non-zero = tool), e.g. from an external segmenter or manual labels.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np

from dvrkds.errors import InputError
from dvrkds.vision.colour import (ROI_MARGIN, _refine_edges_full, chroma_cap, disk, filter_components, grey_background,
                                  refine_edges, saturation_mask, unlit_periphery)
from dvrkds.vision.prior import REF_WIDTH, apply_prior, check_prior
from dvrkds.vision.scale import reduced_mask, reduction

BACKENDS = ("hsv", "sam2", "files")
#: how tool masks are stored: PNG without row filters (a quarter of the encoding time of a flat mask)
PNG_MASK = [cv2.IMWRITE_PNG_COMPRESSION, 1] + ([cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE] if hasattr(cv2, "IMWRITE_PNG_FILTER") else [])


class HsvSegmenter:
    """The hsv back-end (see the module docstring); the options are params.yaml's `segment` keys.
    The keyword-only ones are off at 0 (the thresholds of the colour model before they existed)."""

    def __init__(self, sat_min: int = 40, sat_max: int = 120, open_px: int = 5, close_px: int = 5, min_area_px: int = 300,
                 edge_chroma: float = 0.55, edge_px: int = 5, *, grey_bg_border: float = 0.0, grey_bg_contrast: float = 0.0,
                 specular_v: int = 0, min_width_px: int = 0, comp_chroma_max: float = 0.0, pixel_chroma_max: float = 0.0,
                 prior_dilate_px: int = 0, prior_max_shift_px: float = 0.0, prior_min_overlap: float = 0.0,
                 prior_bg_ratio: float = 0.0, grey_bg_fill_px: int = 0, vignette_ratio: float = 0.0,
                 max_width: int = 0) -> None:
        if not 0 <= int(sat_min) <= int(sat_max) <= 255:
            raise InputError(f"params.yaml segment: need 0 <= sat_min <= sat_max <= 255, got {sat_min}, {sat_max}")
        self.sat_min, self.sat_max = int(sat_min), int(sat_max)
        self.min_area = int(min_area_px)
        self.edge_chroma = float(edge_chroma)
        self.k_edge = disk(edge_px)
        self.k_open, self.k_close = disk(open_px), disk(close_px)
        self.grey_bg = (float(grey_bg_border), float(grey_bg_contrast))
        self.specular_v, self.min_width, self.chroma_max = int(specular_v), int(min_width_px), float(comp_chroma_max)
        self.prior_dilate_px, self.prior_min_overlap = int(prior_dilate_px), float(prior_min_overlap)
        self.prior_bg_ratio, self.prior_max_shift_px = float(prior_bg_ratio), float(prior_max_shift_px)
        self.pixel_chroma_max = float(pixel_chroma_max)
        self.grey_fill_px, self.vignette_ratio = int(grey_bg_fill_px), float(vignette_ratio)
        self.max_width = int(max_width)

    def segment(self, image: np.ndarray, side: str = "left", pair_index: int = 0,
                prior: Optional[np.ndarray] = None) -> np.ndarray:
        """(H, W, 3) BGR -> (H, W) uint8 0/255 tool mask; `prior`: (H, W) mask of where the tool
        should be (the silhouette of the observed pose; non-zero = tool), or None. An image wider
        than `max_width` (0: no limit) is segmented at 1/k of its size (k the least integer with
        W // k <= max_width) and the mask brought back to full size (linear, thresholded at half)."""
        p = None if prior is None else check_prior(prior, image)
        k = reduction(image.shape[1], self.max_width)
        if k > 1:
            H, W = image.shape[:2]
            small = (max(1, W // k), max(1, H // k))
            sp = None if p is None else reduced_mask(p, k) > 0
            m = self._segment(cv2.resize(image, small, interpolation=cv2.INTER_AREA), sp)
            return cv2.compare(cv2.resize(m, (W, H), interpolation=cv2.INTER_LINEAR), 127, cv2.CMP_GT)
        return self._segment(image, p)

    def _segment(self, image: np.ndarray, p: Optional[np.ndarray]) -> np.ndarray:
        """`segment` at the image's own size; p: the prior as a bool mask, or None."""
        _, s, v = cv2.split(cv2.cvtColor(image, cv2.COLOR_BGR2HSV))  # the hue is not used
        mask, thr = saturation_mask(s, v, self.sat_min, self.sat_max)
        mask = chroma_cap(s, v, mask, self.pixel_chroma_max)
        mask = grey_background(s, v, mask, *self.grey_bg, thr, _scaled(self.grey_fill_px, image))
        if self.k_open is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.k_open)
        if self.k_close is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self.k_close)
        if p is None:  # the colour model alone: its shape and colour tell tool from look-alikes
            mask = filter_components(mask, s, v, self.min_area, self.min_width, self.specular_v, self.chroma_max,
                                     unlit_periphery(v, self.vignette_ratio))
        else:  # the prior says which components are the tool
            mask = filter_components(mask, s, v, self.min_area, 0, 0, 0.0)
        if self.edge_chroma > 0 and self.k_edge is not None:
            mask = refine_edges(s, v, mask, self.edge_chroma, self.k_edge)
        if p is not None:
            mask = apply_prior(s, v, mask, p, self.prior_dilate_px, self.prior_max_shift_px, self.prior_min_overlap,
                               self.prior_bg_ratio, self.min_area, self.k_open, self.k_close)
        return mask

    ROI_MARGIN = ROI_MARGIN

    def _refine_edges(self, s: np.ndarray, v: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return refine_edges(s, v, mask, self.edge_chroma, self.k_edge)

    def _refine_edges_full(self, s: np.ndarray, v: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return _refine_edges_full(s, v, mask, self.edge_chroma, self.k_edge)


def _scaled(px: int, image: np.ndarray) -> int:
    """A size given at REF_WIDTH px image width (as the prior's shift is), at this image's width."""
    return int(round(px * image.shape[1] / REF_WIDTH))


class FileSegmenter:
    def __init__(self, masks_dir: str, trajectory: str) -> None:
        if not masks_dir:
            raise InputError("params.yaml segment.masks_dir is empty; set it to the folder of the mask files (backend files)")
        self.root = Path(masks_dir) / trajectory
        if not self.root.is_dir():
            raise InputError(f"segment.masks_dir: {self.root} does not exist (expected <masks_dir>/<trajectory>/<side>/<pair_index:06d>.png)")

    def segment(self, image: np.ndarray, side: str = "left", pair_index: int = 0,
                prior: Optional[np.ndarray] = None) -> np.ndarray:
        """The stored mask (a prior is not used: the masks are final)."""
        path = self.root / side / f"{int(pair_index):06d}.png"
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise InputError(f"mask file {path} is missing or unreadable")
        if m.shape != image.shape[:2]:
            raise InputError(f"mask file {path} is {m.shape[1]}x{m.shape[0]}, the images are {image.shape[1]}x{image.shape[0]}")
        return np.where(m > 0, 255, 0).astype(np.uint8)


class Sam2Segmenter:
    """SAM 2 image predictor, prompted per image with a box: the prior's, grown by the hand-eye error
    (`prior_dilate_px`), when a prior is given; else the hsv mask's."""

    def __init__(self, checkpoint: str, config: Optional[str] = None, device: str = "cpu", **hsv: Any) -> None:
        try:
            from sam2.build_sam import build_sam2  # type: ignore[import-not-found]
            from sam2.sam2_image_predictor import SAM2ImagePredictor  # type: ignore[import-not-found]
        except ImportError:
            raise InputError("segment.backend sam2 needs the sam2 package (pip install sam2); or use backend hsv") from None
        if not checkpoint or not Path(checkpoint).is_file():
            raise InputError(f"segment.sam2_checkpoint {checkpoint!r} is not a file; download a SAM 2 checkpoint and set its path")
        cfg = config or "configs/sam2.1/sam2.1_hiera_s.yaml"
        self.predictor = SAM2ImagePredictor(build_sam2(cfg, checkpoint, device=device))
        self.prompt = HsvSegmenter(**hsv)

    def segment(self, image: np.ndarray, side: str = "left", pair_index: int = 0,
                prior: Optional[np.ndarray] = None) -> np.ndarray:
        box = prompt_box(self.prompt.segment(image) if prior is None else check_prior(prior, image),
                         0 if prior is None else self.prompt.prior_dilate_px)
        if box is None:
            return np.zeros(image.shape[:2], np.uint8)
        self.predictor.set_image(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        masks, scores, _ = self.predictor.predict(box=box[None], multimask_output=False)
        return (np.asarray(masks[0]) > 0).astype(np.uint8) * 255


def prompt_box(mask: np.ndarray, pad: int) -> Optional[np.ndarray]:
    """(4,) float32 box x0, y0, x1, y1 of a mask's non-zero pixels grown by `pad` px (inside the image); None when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    H, W = mask.shape
    return np.array([max(0, xs.min() - pad), max(0, ys.min() - pad), min(W - 1, xs.max() + pad),
                     min(H - 1, ys.max() + pad)], np.float32)


def make_segmenter(backend: str = "hsv", trajectory: str = "", sam2_checkpoint: str = "", masks_dir: str = "", **hsv: Any):
    """The segmenter of a back-end name (see the module docstring); InputError for an unknown one."""
    if backend == "hsv":
        return HsvSegmenter(**hsv)
    if backend == "files":
        return FileSegmenter(masks_dir, trajectory)
    if backend == "sam2":
        return Sam2Segmenter(sam2_checkpoint, **hsv)
    raise InputError(f"params.yaml segment.backend: {backend!r} is not one of {', '.join(BACKENDS)}")
