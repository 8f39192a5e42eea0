"""Stage segment: tool masks of every rectified pair, by the back-end params.yaml names.

`segment_trajectory(rectify_dir, labels_dir, out_dir, trajectory, settings)` writes out_dir/`masks.parquet`:
pair_index int32 (rectify's, i.e. sync's index of the pair in the recording), mask_left,
mask_right (binary: PNG of a single-channel 0/255 mask in rectified pixels), rows in rectify's
order; plus `qc.json` (back-end, pairs, empty masks per side, mean tool area). The `files`
back-end reads `<masks_dir>/<trajectory>/<side>/<pair_index:06d>.png` with that same pair_index.
Back-ends: dvrkds.vision.segmentation.

With `segment.prior` true, each image is segmented with the kinematic prior: the silhouette of the pair's
observation theta_obs (labels.parquet; the tool of labels' qc.json) rasterised in the rectified camera of
rectify's calib.json, undilated (the segmenter allows for the hand-eye error). A pair without a valid
observation is segmented without one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.errors import InputError
from dvrkds.params import Section
from dvrkds.vision.parallel import map_chunks
from dvrkds.vision.segmentation import BACKENDS, PNG_MASK, make_segmenter

MASK_SCHEMA = pa.schema([("pair_index", pa.int32()), ("mask_left", pa.binary()), ("mask_right", pa.binary())])
_SEGMENTERS: dict[str, Any] = {}  # per worker process, by back-end configuration
HSV_KEYS = ("sat_min", "sat_max", "open_px", "close_px", "min_area_px", "edge_chroma", "edge_px", "grey_bg_border",
            "grey_bg_contrast", "specular_v", "min_width_px", "comp_chroma_max", "pixel_chroma_max", "prior_dilate_px",
            "prior_max_shift_px", "prior_min_overlap", "prior_bg_ratio", "grey_bg_fill_px", "vignette_ratio", "max_width")


@dataclass(frozen=True)
class Settings:
    """params.yaml `segment`: the back-end (hsv | sam2 | files), its inputs (a SAM 2 checkpoint, the
    folder of mask files: relative to the workspace root), the hsv back-end's colour model and how
    it uses a kinematic prior (`prior_*`)."""

    backend: str
    sam2_checkpoint: str
    masks_dir: str
    sat_min: int
    sat_max: int
    open_px: int
    close_px: int
    min_area_px: int
    edge_chroma: float
    edge_px: int
    grey_bg_border: float
    grey_bg_contrast: float
    specular_v: int
    min_width_px: int
    comp_chroma_max: float
    pixel_chroma_max: float
    prior_dilate_px: int
    prior_max_shift_px: float
    prior_min_overlap: float
    prior_bg_ratio: float
    grey_bg_fill_px: int
    vignette_ratio: float
    max_width: int
    prior: bool  # segment with the rendered theta_obs silhouette (the stage's, not the segmenter's option)

    @classmethod
    def from_params(cls, params: Section) -> "Settings":
        p = params.section("segment")
        out = cls(backend=p.choice("backend", BACKENDS), sam2_checkpoint=p.text("sam2_checkpoint"), masks_dir=p.text("masks_dir"),
                  sat_min=p.integer("sat_min", minimum=0), sat_max=p.integer("sat_max", minimum=0),
                  open_px=p.integer("open_px", minimum=0), close_px=p.integer("close_px", minimum=0),
                  min_area_px=p.integer("min_area_px", minimum=0), edge_chroma=p.number("edge_chroma", minimum=0),
                  edge_px=p.integer("edge_px", minimum=0), grey_bg_border=p.number("grey_bg_border", minimum=0),
                  grey_bg_contrast=p.number("grey_bg_contrast", minimum=0), specular_v=p.integer("specular_v", minimum=0),
                  min_width_px=p.integer("min_width_px", minimum=0), comp_chroma_max=p.number("comp_chroma_max", minimum=0),
                  pixel_chroma_max=p.number("pixel_chroma_max", minimum=0), prior_dilate_px=p.integer("prior_dilate_px", minimum=0),
                  prior_max_shift_px=p.number("prior_max_shift_px", minimum=0),
                  prior_min_overlap=p.number("prior_min_overlap", minimum=0), prior_bg_ratio=p.number("prior_bg_ratio", minimum=0),
                  grey_bg_fill_px=p.integer("grey_bg_fill_px", minimum=0), vignette_ratio=p.number("vignette_ratio", minimum=0),
                  max_width=p.integer("max_width", minimum=0), prior=p.boolean("prior"))
        if not out.sat_min <= out.sat_max <= 255:
            raise InputError(f"params.yaml: segment.sat_min, sat_max: need 0 <= sat_min <= sat_max <= 255, got {out.sat_min}, {out.sat_max}")
        if out.backend == "files" and not out.masks_dir:
            raise InputError("params.yaml: segment.masks_dir is empty; set it to the folder of the mask files (backend files)")
        if out.backend == "sam2" and not out.sam2_checkpoint:
            raise InputError("params.yaml: segment.sam2_checkpoint is empty; set it to a SAM 2 checkpoint file (backend sam2)")
        return out

    def at_root(self, root: Path) -> "Settings":
        """The same settings with a relative masks_dir made absolute under the workspace root."""
        if self.masks_dir and not Path(self.masks_dir).is_absolute():
            return replace(self, masks_dir=str(Path(root) / self.masks_dir))
        return self

    def options(self, trajectory: str) -> dict[str, Any]:
        """make_segmenter's keyword arguments for one trajectory (the colour model's options for hsv and sam2, its prompt)."""
        hsv = {k: getattr(self, k) for k in HSV_KEYS} if self.backend in ("hsv", "sam2") else {}
        return dict(trajectory=trajectory, sam2_checkpoint=self.sam2_checkpoint, masks_dir=self.masks_dir, **hsv)


def rendered_priors(camera: dict | None, thetas: dict[int, list[float]], tool: str, pairs: list[int]) -> dict[int, np.ndarray]:
    """{pair: (2, H, W) uint8 silhouettes (left, right)} of the pairs with an observation."""
    if camera is None:
        return {}
    from dvrkds.camera.model import StereoCamera
    from dvrkds.kinematics.tables import TOOLS
    from dvrkds.render.priors import prior_silhouettes

    have = [p for p in pairs if p in thetas]
    if not have:
        return {}
    masks = prior_silhouettes(np.array([thetas[p] for p in have], np.float64), TOOLS[tool], StereoCamera(**camera))
    return dict(zip(have, masks))


def _segment_group(task: tuple) -> list[tuple[int, bytes, bytes, int, int]]:
    """(images.parquet, row group, back-end, options, camera, {pair: theta_obs}, tool) -> [(pair, left PNG, right PNG,
    left area, right area)]; camera None: no prior."""
    src, g, backend, options, camera, thetas, tool = task
    cv2.setNumThreads(1)
    key = json.dumps([backend, options], sort_keys=True, default=str)
    if key not in _SEGMENTERS:
        _SEGMENTERS[key] = make_segmenter(backend, **options)
    seg = _SEGMENTERS[key]
    t = pq.ParquetFile(src).read_row_group(g)
    pairs = [int(p) for p in t["pair_index"].to_pylist()]
    priors = rendered_priors(camera, thetas, tool, pairs)
    out = []
    for p, a, b in zip(pairs, t["image_left"].to_pylist(), t["image_right"].to_pylist()):
        row: list[Any] = [p]
        areas = []
        for k, (side, data) in enumerate((("left", a), ("right", b))):
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(f"{src}: pair {p}: the {side} rectified image cannot be decoded; re-run rectify")
            prior = priors[p][k] if p in priors else None
            m = seg.segment(img, side, p, prior=prior)
            areas.append(int(cv2.countNonZero(m)))
            row.append(cv2.imencode(".png", m, PNG_MASK)[1].tobytes())
        out.append((*row, *areas))
    return out


def prior_inputs(rectify_dir: Path, labels_dir: Path) -> tuple[dict, dict[int, list[float]], str]:
    """The prior's inputs: the rectified camera (StereoCamera's fields, from rectify's calib.json), the valid
    observations {pair: theta_obs (10,)} and the tool (labels' qc.json)."""
    cal_path, lab_path, qc_path = rectify_dir / "calib.json", labels_dir / "labels.parquet", labels_dir / "qc.json"
    for path in (cal_path, lab_path, qc_path):
        if not path.is_file():
            raise InputError(f"{path} is missing; run the rectify and labels stages first (segment.prior is true)")
    cal = json.loads(cal_path.read_text())
    P = np.asarray(cal["P_left"], np.float64)
    camera = {"width": int(cal["width"]), "height": int(cal["height"]), "fx": float(P[0, 0]), "fy": float(P[1, 1]),
              "cx": float(P[0, 2]), "cy": float(P[1, 2]), "baseline": float(cal["baseline_m"])}
    lab = pq.read_table(lab_path, columns=["pair_index", "theta_obs", "obs_valid"])
    thetas = {int(p): list(th) for p, th, ok in zip(lab["pair_index"].to_pylist(), lab["theta_obs"].to_pylist(),
                                                     lab["obs_valid"].to_pylist()) if ok}
    from dvrkds.stages.labels import labels_tool  # (here: labels imports torch)

    return camera, thetas, labels_tool(qc_path)


def segment_trajectory(rectify_dir: Path | str, labels_dir: Path | str | None, out_dir: Path | str, trajectory: str,
                       settings: Settings) -> dict[str, Any]:
    """Masks of every pair of one trajectory (see the module docstring), in the frame pool of
    `dvrkds.vision.parallel` when one was started. labels_dir: the labels stage's folder of the trajectory
    (read when settings.prior). Returns the QC record."""
    src = Path(rectify_dir) / "images.parquet"
    out = Path(out_dir)
    backend, options = settings.backend, settings.options(trajectory)
    make_segmenter(backend, **options)  # fail early (and once) on a bad back-end configuration
    camera, thetas, tool = None, {}, ""
    if settings.prior:
        if labels_dir is None:
            raise InputError("params.yaml: segment.prior is true, which needs the labels stage's folder of the trajectory")
        camera, thetas, tool = prior_inputs(Path(rectify_dir), Path(labels_dir))
    out.mkdir(parents=True, exist_ok=True)
    pf = pq.ParquetFile(src)
    pair_col = pf.schema_arrow.get_field_index("pair_index")
    tasks = []
    for g in range(pf.num_row_groups):
        st = pf.metadata.row_group(g).column(pair_col).statistics
        lo, hi = (st.min, st.max) if st is not None and st.has_min_max else (-1, 1 << 40)
        tasks.append((str(src), g, backend, options, camera, {p: th for p, th in thetas.items() if lo <= p <= hi}, tool))
    pairs, empty, area = 0, {"left": 0, "right": 0}, []
    with pq.ParquetWriter(out / "masks.parquet", MASK_SCHEMA, compression="none") as w:
        for rows in map_chunks(_segment_group, tasks):
            cols = list(zip(*rows)) if rows else [[]] * 5
            w.write_table(pa.table([pa.array(c, f.type) for c, f in zip(cols[:3], MASK_SCHEMA)], schema=MASK_SCHEMA))
            pairs += len(rows)
            for r in rows:
                empty["left"] += r[3] == 0
                empty["right"] += r[4] == 0
                area += [r[3], r[4]]
    qc = {"backend": backend, "prior": settings.prior, "pairs_with_prior": len(thetas), "pairs": pairs, "empty_masks": empty, "mean_area_px": float(np.mean(area)) if area else None}
    (out / "qc.json").write_text(json.dumps(qc, indent=1))
    return qc


