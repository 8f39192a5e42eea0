"""The five recording scenarios of the paper (section II.C) and their appearance.

Each scenario is a textured board (a plane in the world, seen through a homography as the ECM
moves) plus optional occluders made of capsules: pegs standing on a pegboard, rings resting on
pegs, an object held in the jaws. Occluders hide the instrument wherever they are nearer to the
camera along a pixel's ray, so masks, keypoint visibility and edges see real occlusions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

SCENARIOS = ("plain", "tissue", "pegboard", "grasping", "ring_transfer")

#: Texture resolution (px per metre) and extent (m) of the board plane, centred under the view.
TEXTURE_PX_PER_M = 4000.0
TEXTURE_EXTENT_M = (0.32, 0.26)


@dataclass
class Occluder:
    """Capsules in a frame: 'world' (fixed) or 'jaw' (moving with the wrist-yaw frame)."""

    name: str
    frame: str
    endpoints: np.ndarray  # (P, 2, 3) in that frame (m)
    radii: np.ndarray  # (P,)
    color: tuple[int, int, int]  # BGR


@dataclass
class ScenarioLayout:
    """What a scenario puts in the world. The board plane is z = board_z in the world (ECM RCM)
    frame, its texture centred on (0, 0)."""

    name: str
    texture: np.ndarray  # (H, W, 3) uint8 BGR
    board_z: float
    occluders: list[Occluder] = field(default_factory=list)
    grasp_load: bool = False  # shaft deflection under grasping load


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """Band-limited noise in [-1, 1] (Gaussian-blurred white noise)."""
    small = (max(2, int(shape[0] / scale_px)), max(2, int(shape[1] / scale_px)))
    n = rng.standard_normal(small).astype(np.float32)
    n = cv2.resize(n, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    n /= max(float(np.abs(n).max()), 1e-6)
    return n


def _texture_size() -> tuple[int, int]:
    return int(TEXTURE_EXTENT_M[1] * TEXTURE_PX_PER_M), int(TEXTURE_EXTENT_M[0] * TEXTURE_PX_PER_M)


def plain_texture(rng: np.random.Generator) -> np.ndarray:
    """A surgical drape: saturated blue-green cloth with a fine weave and folds."""
    h, w = _texture_size()
    base = np.array([150, 120, 30], np.float32) + rng.uniform(-15, 15, 3)
    folds = 0.18 * _smooth_noise(rng, (h, w), 180) + 0.06 * _smooth_noise(rng, (h, w), 25)
    weave = 0.04 * np.sin(np.arange(w)[None, :] * 1.7) * np.sin(np.arange(h)[:, None] * 1.7)
    img = base[None, None] * (1 + folds + weave)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def tissue_texture(rng: np.random.Generator) -> np.ndarray:
    """Tissue-like: pink-red, mottled, with darker vessels and specular wet spots."""
    h, w = _texture_size()
    base = np.array([95, 95, 190], np.float32) + rng.uniform(-10, 10, 3)
    mottle = 0.25 * _smooth_noise(rng, (h, w), 90) + 0.1 * _smooth_noise(rng, (h, w), 15)
    img = base[None, None] * (1 + mottle)[..., None]
    vessels = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(8, 15))):
        pts = [rng.uniform([0, 0], [w, h])]
        for _ in range(12):
            pts.append(pts[-1] + rng.normal(0, 60, 2))
        cv2.polylines(vessels, [np.array(pts, np.int32)], False, 1.0, int(rng.integers(3, 9)), cv2.LINE_AA)
    vessels = cv2.GaussianBlur(vessels, (0, 0), 3)
    img *= (1 - 0.45 * vessels)[..., None]
    img[..., 2] += 20 * vessels
    spec = np.clip(_smooth_noise(rng, (h, w), 12) - 0.85, 0, None) * 6
    img += 255 * spec[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def pegboard_texture(rng: np.random.Generator) -> np.ndarray:
    """A training pegboard: light green-grey board with a grid of dark holes."""
    h, w = _texture_size()
    base = np.array([140, 175, 120], np.float32) + rng.uniform(-10, 10, 3)
    img = base[None, None] * (1 + 0.06 * _smooth_noise(rng, (h, w), 60))[..., None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    pitch = int(0.012 * TEXTURE_PX_PER_M)
    for y in range(pitch // 2, h, pitch):
        for x in range(pitch // 2, w, pitch):
            cv2.circle(img, (x, y), int(0.0018 * TEXTURE_PX_PER_M), (45, 60, 40), -1, cv2.LINE_AA)
    return img


def _ring(centre: np.ndarray, radius: float, tube: float, segments: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A horizontal ring (torus in the z = centre_z plane) as a loop of capsules."""
    phi = np.linspace(0, 2 * math.pi, segments + 1)
    pts = centre + radius * np.stack((np.cos(phi), np.sin(phi), np.zeros_like(phi)), axis=-1)
    return np.stack((pts[:-1], pts[1:]), axis=1), np.full(segments, tube)


def make_layout(name: str, rng: np.random.Generator, wrist_world: np.ndarray) -> ScenarioLayout:
    """The layout of one scenario around the instrument's nominal wrist position (world frame)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")
    board_z = float(wrist_world[2] - rng.uniform(0.035, 0.05))
    if name == "plain":
        return ScenarioLayout(name, plain_texture(rng), board_z)
    if name == "tissue":
        return ScenarioLayout(name, tissue_texture(rng), board_z)
    layout = ScenarioLayout(name, pegboard_texture(rng), board_z, grasp_load=(name == "grasping"))
    # Pegs on the 12 mm grid near the view, standing 20-32 mm tall.
    pitch = 0.012
    cx, cy = wrist_world[0], wrist_world[1]
    pegs = []
    for i in range(-3, 4):
        for j in range(-3, 4):
            if rng.uniform() < 0.3:
                x = round((cx + i * 2 * pitch) / pitch) * pitch
                y = round((cy + j * 2 * pitch) / pitch) * pitch
                height = rng.uniform(0.02, 0.032)
                pegs.append(((x, y, board_z), (x, y, board_z + height)))
    if pegs:
        layout.occluders.append(Occluder("pegs", "world", np.array(pegs), np.full(len(pegs), 0.0022), (150, 150, 225)))
    if name == "ring_transfer":
        for k, (a, b) in enumerate(pegs[:3]):
            ends, radii = _ring(np.array(a) + [0, 0, 0.004 + 0.003 * k], 0.008, 0.0016)
            layout.occluders.append(Occluder(f"ring_{k}", "world", ends, radii, (40, 40, 200)))
        # a ring carried in the jaws: in the wrist-yaw DH frame, around the jaw axis (y)
        ends, radii = _ring(np.zeros(3), 0.007, 0.0015)
        ends = ends[..., [0, 2, 1]] + np.array([0.0, 0.0085, 0.0])  # ring plane x-y -> x-z, at the jaw tips
        layout.occluders.append(Occluder("carried_ring", "jaw", ends, radii, (40, 180, 230)))
    if name == "grasping":
        # a small foam block held between the jaw tips
        block = np.array([[[0.0, 0.0075, -0.004], [0.0, 0.0075, 0.004]]])
        layout.occluders.append(Occluder("grasped_block", "jaw", block, np.array([0.0025]), (60, 200, 240)))
    return layout


def board_homography(T_cam_world: np.ndarray, K: np.ndarray, board_z: float) -> np.ndarray:
    """(3, 3) homography from texture pixels of the board plane to rectified image pixels."""
    s = 1.0 / TEXTURE_PX_PER_M
    h, w = _texture_size()
    # texture (u, v) -> world (x, y, board_z): x = (u - w/2) s, y = (v - h/2) s
    M = np.array([[s, 0, -w / 2 * s], [0, s, -h / 2 * s], [0, 0, 1.0]])
    R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
    plane = np.column_stack((R[:, 0], R[:, 1], R[:, 2] * board_z + t))
    return K @ plane @ M
