"""Live pose correction: `Corrector` runs the pipeline's per-frame chain (rectify, segment, shaft
lines, observation from the measured joints, the network) on one stereo pair at a time.

    c = Corrector.from_params("data/models/finetuned", "calib/seen", "params.yaml")
    c.push_joints(stamp_ns, psm_q, jaw, ecm_q)      # at the joints' rate (a short buffer)
    pose = c.step(left_jpeg, right_jpeg, stamp_ns)  # per stereo pair -> CorrectedPose

The features come from `dvrkds.correction.frame` (the same functions the offline path uses), so
that fed the same rectified images it gives the evaluate stage's prediction.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dvrkds.camera import read_ros_stereo
from dvrkds.camera.rectify_maps import INTERPOLATION, reduced_rectification_maps
from dvrkds.correction.checkpoint import load_model
from dvrkds.correction.frame import PairFeatures, pair_batch
from dvrkds.correction.side_chain import REDUCED_DECODE, SideChain, Silhouette
from dvrkds.correction.training import predict, sides_of
from dvrkds.errors import InputError
from dvrkds.geometry import invert_transform
from dvrkds.heap import keep_freed_blocks
from dvrkds.kinematics.parametrization import theta_to_eef
from dvrkds.kinematics.tables import TOOLS
from dvrkds.labels.observation import T_cam_psm_rcm, observed_pose
from dvrkds.registration import Registration, read_registration_source
from dvrkds.render.priors import SIDES, prior_frames, prior_shaft_edges
from dvrkds.render.tool_render import render_theta_split
from dvrkds.timeseries import StampedRows, resample
from dvrkds.tool import KEYPOINT_NAMES
from dvrkds.vision.scale import reduction
from dvrkds.vision.segmentation import HsvSegmenter, Sam2Segmenter, make_segmenter


@dataclass
class CorrectedPose:
    """The corrected pose of one stereo pair (metres, radians)."""

    stamp_ns: int
    T_cam_eef: np.ndarray  # (4, 4) in the rectified left camera frame (CRTK measured_cp)
    T_rcm_eef: np.ndarray  # (4, 4) in the arm's RCM base frame (the dVRK's local/measured_cp)
    jaw: float
    theta: np.ndarray  # (10,) theta_hat
    theta_obs: np.ndarray  # (10,) the observation it corrected
    latency_s: float

    @property
    def correction(self) -> np.ndarray:
        """(10,) theta_hat - theta_obs."""
        return self.theta - self.theta_obs


def _registration(path: Path, T_ecm_psm: np.ndarray | None) -> Registration:
    """registration.yaml, its base-to-base transform replaced by T_ecm_psm (4, 4) when given."""
    if read_registration_source(path) == "suj":
        if T_ecm_psm is None:
            raise InputError(f"{path}: says registration: suj; pass the recording's T_ecm_psm (Corrector(..., T_ecm_psm=...), "
                             "from its setup joints: dvrkds.stages.suj_table.resolve_registration)")
        return Registration.read_suj(path, _rigid(T_ecm_psm))
    reg = Registration.read(path)
    return reg if T_ecm_psm is None else dataclasses.replace(reg, T_ecm_psm=_rigid(T_ecm_psm))


def _rigid(T) -> np.ndarray:
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4):
        raise InputError(f"T_ecm_psm: need a (4, 4) rigid transform, got shape {T.shape}")
    if not np.isfinite(T).all() or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise InputError("T_ecm_psm: not a rigid transform (its rotation is not orthonormal or its last row is not 0 0 0 1)")
    return T


class Corrector:
    """See the module docstring. segment / hough: make_segmenter's and shaft_lines' keyword
    arguments (None: the hsv back-end's and shaft_lines' own defaults, the colour model's later
    tests off; `from_params` takes a workspace's params.yaml); lag_ms: the joints are read at the image
    stamp minus this; max_gap_s: as sync.max_interpolation_gap_s; threads: torch's intra-op
    threads (None: left as they are); parallel: a worker thread decodes and rectifies both images
    while this one computes theta_obs's priors and rendering, then runs the right image's
    segmentation and lines beside the left one's (not with the sam2 back-end, whose predictor holds
    per-image state). `close()` (or a `with` block) stops the worker. Call `push_joints` and `step`
    from one thread (a ROS node's single-threaded executor does).
    T_ecm_psm: (4, 4) the base-to-base transform in place of registration.yaml's; required when it
    says `registration: suj` (the recording's, `dvrkds.stages.suj_table.resolve_registration`).
    segment_prior, lines_prior: as params.yaml's segment.prior and features.prior, the silhouette
    of theta_obs guides the segmentation and its projected shaft the lines. stored_jpeg_quality:
    each rectified image is encoded as JPEG at this quality and decoded again, as the rectify stage
    stores it for the offline path (`dvrkds correct` then gives the evaluate stage's poses; about
    1 ms per image at 640x480); None: not (live use). reduced: live (stored_jpeg_quality None), when
    the hsv segmentation works at 1/k of the images (segment.max_width; k 2, 4 or 8 dividing their
    size), each chain decodes and rectifies at 1/k too (`dvrkds.correction.side_chain`): at 1280x1024
    half the CPU time, with features that differ from the offline path's by a resampling
    (docs/model.md); `step_rectified` and `dvrkds correct` keep the full-size chain. keep_heap: this
    process's malloc keeps freed image-sized blocks for the next frame (`dvrkds.heap`, process-wide:
    without it each frame's new images cost page faults)."""

    def __init__(self, model_dir: Path | str, calib_dir: Path | str, segment: dict[str, Any] | None = None,
                 hough: dict[str, Any] | None = None, lag_ms: float = 0.0, max_gap_s: float = 0.05,
                 interpolation: str = "linear", buffer_s: float = 2.0, threads: int | None = None,
                 parallel: bool = True, T_ecm_psm: np.ndarray | None = None, segment_prior: bool = False,
                 lines_prior: bool = False, stored_jpeg_quality: int | None = None, reduced: bool = True,
                 keep_heap: bool = True) -> None:
        calib_dir = Path(calib_dir)
        for f in ("left.yaml", "right.yaml", "registration.yaml"):
            if not (calib_dir / f).is_file():
                raise InputError(f"{calib_dir / f}: missing; give the calibration set of this recording (calib/<set>/)")
        if interpolation not in INTERPOLATION:
            raise InputError(f"interpolation {interpolation!r} is not one of {', '.join(INTERPOLATION)}")
        self.model = load_model(model_dir)
        self.cfg = self.model.cfg
        self.calib = read_ros_stereo(calib_dir)
        self.camera = self.calib.to_stereo_camera()
        rendered = self.camera.resized(self.cfg.image_width, self.cfg.image_height)
        if (rendered.width, rendered.height) != (self.cfg.image_width, self.cfg.image_height):
            raise InputError(f"{Path(model_dir) / 'config.json'}: the model takes {self.cfg.image_width}x{self.cfg.image_height} "
                             f"images, {calib_dir}'s are {self.calib.width}x{self.calib.height} (another aspect ratio); "
                             "use a model trained on this camera")
        self.registration = _registration(calib_dir / "registration.yaml", T_ecm_psm)
        self.tool = TOOLS[self.registration.tool]
        self.segmenter = make_segmenter("hsv") if segment is None else make_segmenter(**segment)
        self.hough = dict(hough or {})
        self.lag_ns = int(round(lag_ms * 1e6))
        self.max_gap_ns = int(round(max_gap_s * 1e9))
        self.buffer_ns = int(round(buffer_s * 1e9))
        self.interp = INTERPOLATION[interpolation]
        self.joints = StampedRows(11, self.buffer_ns)  # psm (6,), jaw, ecm (4,)
        self.model_dir = Path(model_dir)
        self.size = (self.cfg.image_width, self.cfg.image_height)
        if threads:
            torch.set_num_threads(threads)
        self.segment_prior, self.lines_prior = bool(segment_prior), bool(lines_prior)
        if stored_jpeg_quality is not None and not 1 <= int(stored_jpeg_quality) <= 100:
            raise InputError(f"stored_jpeg_quality: {stored_jpeg_quality} is not a JPEG quality from 1 to 100")
        self.stored_jpeg_quality = None if stored_jpeg_quality is None else int(stored_jpeg_quality)
        k = self._reduction() if reduced and self.stored_jpeg_quality is None else 1
        self.chains = {s: SideChain(s, self.calib.camera(s).width, self.calib.camera(s).height,
                                    self.calib.rectification_maps(s, cv2.CV_16SC2), self.interp,
                                    self.segmenter, self.hough, self.size, self.stored_jpeg_quality, k,
                                    reduced_rectification_maps(self.calib.camera(s), k, cv2.CV_16SC2) if k > 1 else None)
                       for s in SIDES}
        if keep_heap:
            keep_freed_blocks()
        parallel = parallel and not isinstance(self.segmenter, Sam2Segmenter)
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="corrector") if parallel else None

    def _reduction(self) -> int:
        """k of the reduced chains (see the class docstring), 1 when they cannot be used."""
        if not isinstance(self.segmenter, HsvSegmenter):
            return 1
        k = reduction(self.calib.width, self.segmenter.max_width)
        lines_k = reduction(self.calib.width, int(self.hough.get("max_width", 0)))
        fits = k in REDUCED_DECODE and self.calib.width % k == 0 and self.calib.height % k == 0
        return k if fits and lines_k >= k else 1  # lines searched at full size need the full-size mask

    @classmethod
    def from_params(cls, model_dir: Path | str, calib_dir: Path | str, params_path: Path | str, trajectory: str = "",
                    as_stored: bool = False, **kw: Any) -> "Corrector":
        """A Corrector with a workspace's params.yaml `rectify` interpolation, `segment` and
        `features` settings (back-end, colour model, priors, Hough), as `dvrkds correct` makes it;
        as_stored: the rectified images also go through the rectify stage's JPEG
        (`rectify.jpeg_quality`, as the offline path read them); kw: the other arguments."""
        from dvrkds.files import load_yaml
        from dvrkds.params import Section
        from dvrkds.stages import features, rectify, segment

        taken = sorted(set(kw) & {"segment", "hough", "interpolation", "segment_prior", "lines_prior", "stored_jpeg_quality"})
        if taken:
            raise InputError(f"Corrector.from_params: {', '.join(taken)} come from {params_path}; change them there "
                             "or build Corrector(...) directly")
        params = Section(load_yaml(Path(params_path)), "")
        rect = rectify.Settings.from_params(params)
        seg = segment.Settings.from_params(params).at_root(Path(params_path).parent)
        feat = features.Settings.from_params(params)
        return cls(model_dir, calib_dir, segment=dict(backend=seg.backend, **seg.options(trajectory)), hough=feat.hough(),
                   interpolation=rect.interpolation, segment_prior=seg.prior, lines_prior=feat.prior,
                   stored_jpeg_quality=rect.jpeg_quality if as_stored else None, **kw)

    def close(self) -> None:
        """Stops the worker thread (`parallel`); the Corrector still works after, on one thread."""
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None

    def __enter__(self) -> "Corrector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- joints ------------------------------------------------------------------------------

    def push_joints(self, stamp_ns: int, psm_q, jaw: float, ecm_q) -> None:
        """One joint reading (measured PSM (6,), jaw, ECM (4,)); readings older than buffer_s
        before the newest are dropped. Push them in time order."""
        self.joints.push(int(stamp_ns), np.concatenate([np.asarray(psm_q, np.float64).reshape(6), [float(jaw)],
                                                        np.asarray(ecm_q, np.float64).reshape(4)]))

    def joints_at(self, stamp_ns: int) -> tuple[np.ndarray, float, np.ndarray] | None:
        """(psm (6,), jaw, ecm (4,)) interpolated at stamp_ns - lag as the sync stage does; the newest
        reading when the stamp is past it by at most max_gap_s (live: the next one is not here yet);
        None when neither."""
        if not len(self.joints):
            return None
        at = int(stamp_ns) - self.lag_ns
        stamps, values = self.joints.arrays()
        v, ok = resample(stamps, values, np.array([at]), self.max_gap_ns)
        if not ok[0]:
            if not 0 <= at - stamps[-1] <= self.max_gap_ns:
                return None
            v = values[-1:].copy()
        return v[0, :6], float(v[0, 6]), v[0, 7:]

    # ---- frames ------------------------------------------------------------------------------

    def rectify(self, left, right) -> tuple[np.ndarray, np.ndarray]:
        """Raw images (JPEG bytes or BGR arrays) -> rectified BGR images, as the rectify stage remaps,
        at the chains' working size (1/k when `reduced`)."""
        return self.chains["left"].rectified(left), self.chains["right"].rectified(right)

    def guides(self, theta_obs: np.ndarray) -> dict[str, tuple]:
        """{side: (silhouette, shaft edges (2, 2) or None)} of theta_obs (10,), as the segment stage
        (segment_prior) and the features stage (lines_prior) compute them. The silhouette is a
        `Silhouette`, rendered when called at the size its chain works at (`SideChain.guide`), or None."""
        if not (self.segment_prior or self.lines_prior):
            return {}
        frames = prior_frames(theta_obs, self.tool)
        lines = prior_shaft_edges(None, self.tool, self.camera, frames)[0] if self.lines_prior else None
        if lines is not None and not np.isfinite(lines).all():
            lines = None  # as the features stage: no expected edges for the pair
        return {side: (Silhouette(frames, self.tool, self.camera, side) if self.segment_prior else None,
                       None if lines is None else lines[k]) for k, side in enumerate(SIDES)}

    def features(self, left, right, rectified: bool = False, guides: dict[str, tuple] | None = None) -> PairFeatures:
        """Both images' features as `step` finds them (rectified: full-size rectified images);
        guides: `guides(theta_obs)`, or None without priors."""
        k = 1 if rectified else self.chains["left"].reduce
        rect = (self.chains["left"].full_size(left), self.chains["right"].full_size(right)) if rectified else self.rectify(left, right)
        return self._pair_features(rect, k, {s: self.chains[s].guide((guides or {}).get(s), k) for s in SIDES})

    def _pair_features(self, rect: tuple, k: int, priors: dict[str, tuple]) -> PairFeatures:
        """Each rectified image (at 1/k) segmented and its lines found, the right one in the worker
        thread when `parallel`; priors: {side: `SideChain.guide`'s (prior, expected lines)}."""
        right_f = self._run(self.chains["right"].features_of, rect[1], k, *priors["right"])
        try:
            left_f = self.chains["left"].features_of(rect[0], k, *priors["left"])
        except BaseException:
            wait([right_f])  # the worker is free again for the next frame; the left image's error first
            raise
        return PairFeatures.of(left_f, right_f.result())

    def _keypoints(self, keypoints) -> tuple[np.ndarray, np.ndarray]:
        K = len(KEYPOINT_NAMES)
        if keypoints is None:
            if self.cfg.use_keypoints:
                raise InputError(f"{self.model_dir / 'config.json'}: the model uses keypoints (use_keypoints) and none were given; "
                                 "pass the DeepLabCut keypoints of both images")
            return np.full((2, K, 2), np.nan), np.zeros((2, K))
        if isinstance(keypoints, tuple):
            kp, conf = keypoints
        else:
            kp, conf = keypoints, None
        kp = np.asarray(kp, np.float64).reshape(2, K, 2)
        conf = np.isfinite(kp).all(-1).astype(np.float64) if conf is None else np.asarray(conf, np.float64).reshape(2, K)
        return kp, conf

    def step(self, left, right, stamp_ns: int, keypoints=None) -> CorrectedPose | None:
        """The corrected pose of one raw stereo pair (JPEG bytes or BGR arrays at the calibration's
        size); keypoints: rectified px (2, K, 2), or ((2, K, 2), confidences (2, K)); None when the
        joints at the stamp are unknown (no reading within max_gap_s)."""
        return self._step(left, right, stamp_ns, keypoints, rectified=False)

    def step_rectified(self, left: np.ndarray, right: np.ndarray, stamp_ns: int, keypoints=None) -> CorrectedPose | None:
        """`step` from rectified BGR images (the offline path's rectified images)."""
        return self._step(left, right, stamp_ns, keypoints, rectified=True)

    def _step(self, left, right, stamp_ns: int, keypoints, rectified: bool) -> CorrectedPose | None:
        # While the worker decodes and rectifies both images (OpenCV, without the GIL), this thread
        # computes what needs only the joints: theta_obs, its silhouettes and shaft edges, and its
        # rendering at the model's size; then each thread runs one image's segmentation and lines.
        t0 = time.perf_counter()
        joints = self.joints_at(stamp_ns)
        if joints is None:
            return None
        psm, jaw, ecm = joints
        k = 1 if rectified else self.chains["left"].reduce
        if rectified:
            left, right = self.chains["left"].full_size(left), self.chains["right"].full_size(right)
        images = None if rectified else self._run(self.rectify, left, right)
        try:
            _, theta_obs = observed_pose(psm[None], [jaw], ecm[None], self.registration)
            guides = self.guides(theta_obs[0])
            priors = {s: self.chains[s].guide(guides.get(s), k) for s in SIDES}
            with torch.no_grad():
                observed = render_theta_split(torch.as_tensor(theta_obs, dtype=torch.float32), self.camera.resized(*self.size),
                                              self.camera, sides_of(self.model), 1.0)
        except BaseException as e:
            if images is not None:
                wait([images])  # the worker is free again for the next frame
                if isinstance(e, Exception) and images.exception() is not None:
                    raise images.exception() from None  # a bad image's error first
            raise
        feats = self._pair_features((left, right) if images is None else images.result(), k, priors)
        kp, conf = self._keypoints(keypoints)
        batch = pair_batch(feats, kp, conf, theta_obs[0], self.camera, *self.size)
        with torch.no_grad():
            theta = predict(self.model, batch, observed=observed).double()
            T_cam_eef = theta_to_eef(theta, self.tool)[0]
            T_cam_rcm = T_cam_psm_rcm(torch.as_tensor(ecm[None], dtype=torch.float64), self.registration)[0]
            T_rcm_eef = invert_transform(T_cam_rcm) @ T_cam_eef
        th = theta[0].numpy()
        return CorrectedPose(int(stamp_ns), T_cam_eef.numpy(), T_rcm_eef.numpy(), float(th[9]), th, theta_obs[0],
                             time.perf_counter() - t0)

    def _run(self, fn, *args) -> Future:
        """fn(*args) in the worker thread (`parallel`), else here, as a Future."""
        if self.pool is not None:
            return self.pool.submit(fn, *args)
        done: Future = Future()
        try:
            done.set_result(fn(*args))
        except BaseException as e:  # raised again by result(), where the worker's would be
            done.set_exception(e)
        return done
