"""The hard campaign: what real surgical video does to the vision, on top of the five scenarios.

Each hard scenario is a base scenario (its board and occluders, drawn from the recording's random
stream as always) plus an `Appearance`: options that are each on or off. Everything the options
draw comes from a stream of their own (`hard_rng`, seeded from the recording's seed), so a hard
scenario with every option off records exactly its base scenario, and the plain scenarios draw
what they always drew.

- metal_highlights: small, nearly white specular spots on the clevis and the jaws;
- wet_highlights: bright unsaturated spots on wet tissue, moving a little as the camera moves;
- pale_patches: pale, low-saturation tissue (fat, fascia) over part of the background;
- white_drape: the background is a white and grey bench drape instead of the scenario's board;
- second_tool: another PSM's Large Needle Driver (grey like ours), in another pose and moving;
  it hides our tool where it is nearer to the camera and is not part of the truth mask;
- suture: thin pale thread lying on the background;
- vignetting: the endoscope's dark, nearly black corners;
- motion_blur: our tool smeared along its image motion during the exposure;
- close_up: the endoscope inserted CLOSE_UP_INSERTION_M further, so the shaft is about a fifth
  of the image wide and runs out of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np
import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.sim.arm import Ecm, Psm
from dvrkds.sim.scenarios import SCENARIOS, TEXTURE_PX_PER_M, ScenarioLayout, _smooth_noise, _texture_size
from dvrkds.sim.scene import DEFAULT_PSM_Q, Scene, psm_base_for_view
from dvrkds.tool import LND_CAPSULES, METAL_COLOR, capsule_endpoints

#: how far further the endoscope is inserted in a close-up (m): the wrist at about 6 cm
CLOSE_UP_INSERTION_M = 0.05
#: the close-up centres the image on the shaft this far behind the wrist (m)
CLOSE_UP_AIM_M = 0.02
#: exposure as a fraction of the frame period (a 180-degree shutter at 30 Hz)
EXPOSURE_S = 1.0 / 60.0
#: the stream of the hard options' draws, next to the recording's seed
_STREAM = 0x4A2D


@dataclass(frozen=True)
class Appearance:
    """Which hard options a recording has (all off: the scenario as it always was)."""

    metal_highlights: bool = False
    wet_highlights: bool = False
    pale_patches: bool = False
    white_drape: bool = False
    second_tool: bool = False
    suture: bool = False
    vignetting: bool = False
    motion_blur: bool = False
    close_up: bool = False

    def names(self) -> tuple[str, ...]:
        """The options that are on, in declaration order."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name))


_COMMON = dict(metal_highlights=True, wet_highlights=True, vignetting=True, motion_blur=True)
#: hard scenario -> (base scenario, its appearance)
HARD_PROFILES: dict[str, tuple[str, Appearance]] = {
    "hard_tissue": ("tissue", Appearance(pale_patches=True, suture=True, **_COMMON)),
    "white_drape": ("plain", Appearance(white_drape=True, metal_highlights=True, vignetting=True, motion_blur=True)),
    "two_tools": ("tissue", Appearance(second_tool=True, **_COMMON)),
    "close_up": ("tissue", Appearance(close_up=True, pale_patches=True, **_COMMON)),
}
HARD_SCENARIOS = tuple(HARD_PROFILES)
ALL_SCENARIOS = SCENARIOS + HARD_SCENARIOS


def expand_scenarios(names: tuple[str, ...]) -> tuple[str, ...]:
    """Scenario names as given, with 'hard' standing for every hard scenario (duplicates dropped)."""
    out: list[str] = []
    for name in names:
        for n in (HARD_SCENARIOS if name == "hard" else (name,)):
            if n not in out:
                out.append(n)
    return tuple(out)


def profile(scenario: str, appearance: Appearance | None = None) -> tuple[str, Appearance]:
    """(base scenario, appearance) of a scenario; `appearance` overrides the scenario's own."""
    base, look = HARD_PROFILES.get(scenario, (scenario, Appearance()))
    return base, look if appearance is None else appearance


def hard_rng(seed: int) -> np.random.Generator:
    """The hard options' own random stream for a recording's seed."""
    return np.random.default_rng([int(seed), _STREAM])


# ---- the board -----------------------------------------------------------------------------------

def white_drape_texture(rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8: a white bench drape, folds shading it to grey, a fine weave, a few creases."""
    h, w = _texture_size()
    base = np.array([222.0, 224.0, 225.0], np.float32) + rng.uniform(-6, 6, 3).astype(np.float32)
    folds = 0.16 * _smooth_noise(rng, (h, w), 200) + 0.05 * _smooth_noise(rng, (h, w), 30)
    weave = 0.03 * np.sin(np.arange(w)[None, :] * 1.9) * np.sin(np.arange(h)[:, None] * 1.9)
    img = base[None, None] * (0.9 + folds + weave)[..., None]
    creases = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(4, 8))):
        p = rng.uniform([0, 0], [w, h])
        q = p + rng.normal(0, 300, 2)
        cv2.line(creases, tuple(int(x) for x in p), tuple(int(x) for x in q), 1.0, int(rng.integers(4, 12)), cv2.LINE_AA)
    img *= (1 - 0.25 * cv2.GaussianBlur(creases, (0, 0), 4))[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def add_pale_patches(texture: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Pale yellowish-white tissue (fat, fascia) over about a quarter of the texture."""
    h, w = texture.shape[:2]
    m = np.clip((_smooth_noise(rng, (h, w), 160) + 0.05) * 3.0, 0.0, 1.0)[..., None]
    pale = np.array([185.0, 205.0, 222.0], np.float32) * (1 + 0.08 * _smooth_noise(rng, (h, w), 20))[..., None]
    return np.clip(texture.astype(np.float32) * (1 - m) + pale * m, 0, 255).astype(np.uint8)


def add_suture(texture: np.ndarray, rng: np.random.Generator, centre_px: tuple[float, float]) -> np.ndarray:
    """Two to four pale suture threads (0.4-0.7 mm thick) lying on the board near `centre_px`."""
    img = texture.copy()
    for _ in range(int(rng.integers(2, 5))):
        p = np.asarray(centre_px) + rng.normal(0, 0.025 * TEXTURE_PX_PER_M, 2)
        heading = rng.uniform(0, 2 * math.pi)
        pts = [p]
        for _ in range(40):
            heading += rng.normal(0, 0.25)
            pts.append(pts[-1] + 0.002 * TEXTURE_PX_PER_M * np.array([math.cos(heading), math.sin(heading)]))
        thick = max(1, int(round(rng.uniform(0.0004, 0.0007) * TEXTURE_PX_PER_M)))
        colour = tuple(float(c) for c in np.array([212.0, 214.0, 226.0]) + rng.uniform(-8, 8, 3))
        cv2.polylines(img, [np.round(np.array(pts) * 16).astype(np.int32)], False, colour, thick, cv2.LINE_AA, 4)
    return img


@dataclass
class WetSpots:
    """Specular spots on wet tissue: bump centres (K, 2) on the board (world x, y, m), bump radii
    (K,) (how far a highlight can wander from its centre), highlight radii (K,) (m)."""

    centres: np.ndarray
    bumps: np.ndarray
    radii: np.ndarray
    strength: float


def wet_spots(rng: np.random.Generator, view_centre: np.ndarray) -> WetSpots:
    """About 40 spots spread over the board around `view_centre` (world x, y)."""
    k = int(rng.integers(30, 50))
    centres = view_centre[None] + rng.uniform([-0.08, -0.06], [0.08, 0.06], (k, 2))
    return WetSpots(centres, rng.uniform(0.002, 0.006, k), rng.uniform(0.0003, 0.0014, k), float(rng.uniform(0.8, 0.95)))


def draw_wet_highlights(image: np.ndarray, spots: WetSpots, T_side_world: np.ndarray, camera: StereoCamera,
                        board_z: float) -> np.ndarray:
    """Bright unsaturated spots on the board as one camera sees them. The highlight of a bump sits
    where its normal faces the light (at the camera), so it moves a little towards the camera's
    position over the board as the camera moves.

    Args:
        image: (H, W, 3) uint8 BGR board image (rectified). T_side_world: (4, 4) world in this camera.
    """
    cam_world = -T_side_world[:3, :3].T @ T_side_world[:3, 3]
    d = cam_world[None, :2] - spots.centres
    shift = np.clip(0.08 * np.linalg.norm(d, axis=1), None, spots.bumps)
    xy = spots.centres + d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9) * shift[:, None]
    p = np.column_stack((xy, np.full(len(xy), board_z))) @ T_side_world[:3, :3].T + T_side_world[:3, 3]
    z = np.maximum(p[:, 2], 1e-3)
    u, v = camera.fx * p[:, 0] / z + camera.cx, camera.fy * p[:, 1] / z + camera.cy
    r = camera.fx * spots.radii / z
    H, W = image.shape[:2]
    layer = np.zeros((H, W), np.float32)
    for ui, vi, ri in zip(u, v, r):
        if -3 * ri < ui < W + 3 * ri and -3 * ri < vi < H + 3 * ri:
            cv2.circle(layer, (int(round(ui * 16)), int(round(vi * 16))), max(16, int(round(ri * 16))), 1.0, -1, cv2.LINE_AA, 4)
    if not layer.any():
        return image
    layer = cv2.GaussianBlur(layer, (0, 0), max(0.8, float(np.median(r)) / 2))
    return _lighten(image, layer * spots.strength)


def _lighten(image: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Blend (H, W, 3) uint8 towards white by (H, W) alpha in [0, 1]."""
    f = image.astype(np.float32)
    return np.clip(f + (255.0 - f) * np.clip(alpha, 0, 1)[..., None], 0, 255).astype(np.uint8)


# ---- the instruments -----------------------------------------------------------------------------

_METAL = np.array([c.color == METAL_COLOR for c in LND_CAPSULES])


def draw_metal_highlights(image: np.ndarray, capsules: np.ndarray, radii: np.ndarray, visible: np.ndarray,
                          camera: StereoCamera, side: str, strength: float = 0.9) -> np.ndarray:
    """Small nearly white specular strokes on the metal capsules (clevis, jaws), where each faces the
    light at the camera, inside the visible tool mask.

    Args:
        capsules: (P, 2, 3) our tool's capsules (left camera frame), in LND_CAPSULES order; radii (P,).
        visible: (H, W) uint8 visible-tool mask.
    """
    eye = camera.eye_offsets((side,))[0]
    H, W = visible.shape
    layer = np.zeros((H, W), np.float32)
    for (a, b), r in zip(capsules[_METAL] - eye, radii[_METAL]):
        u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        mid = 0.5 * (a + b)
        w = -mid - np.dot(-mid, u) * u
        w /= max(np.linalg.norm(w), 1e-9)
        p0, p1 = a + 0.3 * (b - a) + 0.8 * r * w, a + 0.7 * (b - a) + 0.8 * r * w
        if min(p0[2], p1[2]) < 1e-3:
            continue
        q = [(camera.fx * p[0] / p[2] + camera.cx, camera.fy * p[1] / p[2] + camera.cy) for p in (p0, p1)]
        t = max(1, int(round(0.35 * r * camera.fx / mid[2])))
        cv2.line(layer, *[(int(round(x * 16)), int(round(y * 16))) for x, y in q], 1.0, t, cv2.LINE_AA, 4)
    if not layer.any():
        return image
    layer = cv2.GaussianBlur(layer, (0, 0), 0.8) * (visible > 0)
    return _lighten(image, layer * strength)


def motion_kernel(motion_px: np.ndarray) -> np.ndarray | None:
    """(2,) image motion during the exposure (px) -> a normalised line kernel, None under 1 px."""
    length = float(np.hypot(*motion_px))
    if not np.isfinite(length) or length < 1.0:
        return None
    size = int(math.ceil(length)) // 2 * 2 + 3
    k = np.zeros((size, size), np.float32)
    c = size // 2
    a = (c - motion_px / 2) * 16
    b = (c + motion_px / 2) * 16
    cv2.line(k, (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))), 1.0, 1, cv2.LINE_AA, 4)
    return k / k.sum()


def blur_tool(composite: np.ndarray, behind: np.ndarray, visible: np.ndarray, motion_px: np.ndarray) -> np.ndarray:
    """Smear the tool layer of `composite` along its image motion over the scene `behind` it.

    Args:
        composite: (H, W, 3) uint8, the tool over `behind` where `visible` (H, W) uint8 is set.
    """
    k = motion_kernel(motion_px)
    if k is None or not visible.any():
        return composite
    x, y, w, h = cv2.boundingRect(visible)
    pad = k.shape[0]
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(visible.shape[1], x + w + pad), min(visible.shape[0], y + h + pad)
    a = visible[y0:y1, x0:x1].astype(np.float32) / 255.0
    fg = composite[y0:y1, x0:x1].astype(np.float32) * a[..., None]
    ab = cv2.filter2D(a, -1, k, borderType=cv2.BORDER_CONSTANT)
    fgb = cv2.filter2D(fg, -1, k, borderType=cv2.BORDER_CONSTANT)
    out = composite.copy()
    out[y0:y1, x0:x1] = np.clip(behind[y0:y1, x0:x1].astype(np.float32) * (1 - ab[..., None]) + fgb, 0, 255).astype(np.uint8)
    return out


def tool_motion_px(frames_at, t: np.ndarray, camera: StereoCamera) -> np.ndarray:
    """(N,) frame times -> (N, 2) left-image motion (px) of the wrist during each exposure.

    Args:
        frames_at: times (M,) -> (M, 6, 4, 4) torch wrist frames in the left camera frame.
    """
    from dvrkds.camera.model import project_points
    from dvrkds.tool import keypoints_3d

    a = project_points(keypoints_3d(frames_at(t - EXPOSURE_S / 2)), camera, "left").numpy()[:, 1]
    b = project_points(keypoints_3d(frames_at(t + EXPOSURE_S / 2)), camera, "left").numpy()[:, 1]
    return b - a


def second_tool_capsules(scene: Scene, T_world_cam0: np.ndarray, frames0: np.ndarray, t: np.ndarray,
                         ecm_q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The second instrument's capsules (N, P, 2, 3) in the left camera frame at times t (N,).

    Another PSM whose wrist starts 0.5-1.5 cm up our shaft and 1.2-2 cm to its side, nearer to the camera,
    with its shaft coming across ours from the other side; its joints swing slowly (0.1-0.3 Hz).

    Args:
        scene: the true scene (our PSM, the ECM, the camera). T_world_cam0: (4, 4) the left camera at
        the start. frames0: (6, 4, 4) our wrist frames at the start (camera frame). ecm_q: (N, 4).
    """
    R = T_world_cam0[:3, :3]
    wrist = (T_world_cam0 @ frames0[2])[:3, 3]
    back = -(R @ frames0[0][:3, 2])  # along our shaft, away from the tip
    d1 = back[:2] / max(np.linalg.norm(back[:2]), 1e-9)
    n1 = np.array([-d1[1], d1[0]])
    s = float(rng.choice([-1.0, 1.0]))
    xy = wrist[:2] + rng.uniform(0.005, 0.015) * d1 - s * rng.uniform(0.012, 0.02) * n1
    w2 = np.array([xy[0], xy[1], wrist[2] + rng.uniform(0.008, 0.015)])
    tilt = float(rng.uniform(55.0, 65.0))
    az0 = _shaft_azimuth(psm_base_for_view(tuple(w2), tilt, 0.0))
    target = math.degrees(math.atan2(s * n1[1], s * n1[0])) + float(rng.uniform(-25, 25))
    T_world_psm2 = psm_base_for_view(tuple(w2), tilt, target - az0)
    q0 = np.array(DEFAULT_PSM_Q)
    amp = np.array([0.10, 0.08, 0.01, 0.6, 0.4, 0.4]) * rng.uniform(0.5, 1.0, 6)
    freq = rng.uniform(0.1, 0.3, 7)
    phase = rng.uniform(0, 2 * math.pi, 7)
    wave = np.sin(2 * math.pi * freq[None] * t[:, None] + phase[None])
    psm = Psm(T_world_psm2, q0)
    q = np.clip(q0[None] + amp[None] * wave[:, :6], psm.lower + 1e-3, psm.upper - 1e-3)
    jaw = 0.45 + 0.4 * wave[:, 6]
    ecm = Ecm(scene.ecm.base_pose, scene.ecm.get_current_joint_position())
    other = Scene(psm=psm, ecm=ecm, camera=scene.camera, T_tip_cam=scene.T_tip_cam)
    P, J, E = (torch.as_tensor(x, dtype=torch.float64) for x in (q, jaw, ecm_q))
    return capsule_endpoints(other.wrist_frames(P, J, E)).numpy()


def _shaft_azimuth(T_world_psm: np.ndarray) -> float:
    """Azimuth (deg, world x-y) of the shaft from the wrist towards the RCM at the default joints."""
    from dvrkds.kinematics.arms import psm_rollbase

    T = T_world_psm @ psm_rollbase(torch.tensor([DEFAULT_PSM_Q[:3]], dtype=torch.float64))[0].numpy()
    back = -T[:3, 2]
    return math.degrees(math.atan2(back[1], back[0]))


# ---- one recording's hard look -------------------------------------------------------------------

@dataclass
class HardLook:
    """What the imager needs of a recording's appearance: the options and the wet spots."""

    appearance: Appearance
    wet: WetSpots | None = None


def hard_layout(layout: ScenarioLayout, look: Appearance, rng: np.random.Generator,
                view_centre: np.ndarray) -> tuple[ScenarioLayout, HardLook]:
    """The base scenario's layout with the board effects applied, and the imager's HardLook.

    Args:
        view_centre: (2,) world x, y of the board point under the instrument's wrist.
    """
    texture = white_drape_texture(rng) if look.white_drape else layout.texture
    if look.pale_patches:
        texture = add_pale_patches(texture, rng)
    if look.suture:
        h, w = texture.shape[:2]
        texture = add_suture(texture, rng, (w / 2 + view_centre[0] * TEXTURE_PX_PER_M, h / 2 + view_centre[1] * TEXTURE_PX_PER_M))
    wet = wet_spots(rng, np.asarray(view_centre, dtype=np.float64)) if look.wet_highlights else None
    layout.texture = texture
    return layout, HardLook(look, wet)


def vignette_factor(height: int, width: int) -> np.ndarray:
    """(H, W) the endoscope's vignette: 1 inside a circle reaching 90 % of the half diagonal,
    falling smoothly to nearly black in the corners."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r = np.sqrt((xx - width / 2) ** 2 + (yy - height / 2) ** 2) / (0.5 * math.hypot(width, height))
    x = np.clip((r - 0.78) / 0.2, 0.0, 1.0)
    return 1.0 - 0.95 * x * x * (3 - 2 * x)


def second_tool_in_view(table) -> np.ndarray:
    """(N,) bool per truth row: the second instrument is in view (all False in truth files without
    the column). `table`: a pyarrow Table or pandas DataFrame of truth.parquet."""
    names = table.column_names if hasattr(table, "column_names") else list(table.columns)
    if "second_tool_in_view" not in names:
        return np.zeros(len(table), bool)
    col = table["second_tool_in_view"]
    return np.asarray(col.to_numpy() if hasattr(col, "to_numpy") else col, bool)


def close_up_start(scene: Scene, ecm_q0: np.ndarray, look: Appearance) -> np.ndarray:
    """The ECM's starting joints: the rig's, or in a close-up the scope inserted CLOSE_UP_INSERTION_M
    further and turned (yaw, pitch within 0.2 rad) to centre the image on a point of the shaft
    CLOSE_UP_AIM_M behind the wrist, so that the shaft crosses the image and runs out of it."""
    if not look.close_up:
        return ecm_q0
    q = np.asarray(ecm_q0, dtype=np.float64) + np.array([0.0, 0.0, CLOSE_UP_INSERTION_M, 0.0])
    psm, jaw, ecm = scene.state()
    f = scene.wrist_frames(psm, jaw, ecm)[0].numpy()
    from dvrkds.kinematics.arms import ecm_fk

    T_ecm_cam0 = ecm_fk(ecm)[0].numpy() @ scene.T_tip_cam
    aim = T_ecm_cam0 @ np.append(f[2][:3, 3] - CLOSE_UP_AIM_M * f[0][:3, 2], 1.0)  # ECM RCM frame
    g = np.linspace(-0.2, 0.2, 41)
    cand = np.tile(q, (len(g) ** 2, 1))
    cand[:, 0], cand[:, 1] = np.repeat(g, len(g)) + q[0], np.tile(g, len(g)) + q[1]
    T = ecm_fk(torch.as_tensor(cand)).numpy() @ scene.T_tip_cam
    p = np.einsum("nij,j->ni", np.linalg.inv(T), aim)[:, :3]
    off = np.hypot(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2])
    off[p[:, 2] <= 0] = np.inf
    return cand[int(np.argmin(off))]


def frame_inputs(look: Appearance, rng: np.random.Generator, scene: Scene, T_world_cam0: np.ndarray, frames0: np.ndarray,
                 t: np.ndarray, ecm_q: np.ndarray, frames_at) -> dict[str, np.ndarray | None]:
    """Per-frame inputs of the hard options at the frame times t (N,): 'second' (N, P, 2, 3) the
    second instrument's capsules, 'motion' (N, 2) our tool's image motion (px), each None when off.
    (See second_tool_capsules and tool_motion_px for the arguments.)"""
    second = second_tool_capsules(scene, T_world_cam0, frames0, t, ecm_q, rng) if look.second_tool else None
    motion = tool_motion_px(frames_at, t, scene.camera) if look.motion_blur else None
    return {"second": second, "motion": motion}
