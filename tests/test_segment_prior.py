"""Segmentation on synthetic scenes that reproduce what the colour mask got wrong on real frames:
a tool over a white drape, specular highlights on tissue, a pale suture thread, pale tissue, and a
second grey instrument (or retractor) that only the kinematic prior can tell from the tracked one."""

import cv2
import numpy as np
import pytest

from test_labels_common import stage_settings

from dvrkds.errors import InputError
from dvrkds.vision.prior import align_prior
from dvrkds.vision.segmentation import make_segmenter, prompt_box

H, W = 480, 640
SHAFT, METAL = (52, 50, 48), (170, 172, 176)
def _smooth(rng, scale):
    n = cv2.resize(rng.standard_normal((max(2, H // scale), max(2, W // scale))).astype(np.float32), (W, H),
                   interpolation=cv2.INTER_CUBIC)
    return n / np.abs(n).max()


def _draw_tool(canvas, truth, start, end, width, shaft=SHAFT, metal=METAL):
    """A shaft from `start` to `end` (px) then a metal wrist and two jaws; drawn on a float canvas."""
    s, e = np.array(start, float), np.array(end, float)
    d = (e - s) / np.linalg.norm(e - s)
    m = np.zeros((H, W), np.uint8)
    cv2.line(m, tuple(map(int, s)), tuple(map(int, e)), 255, width)
    canvas[m > 0] = shaft
    wrist = np.zeros_like(m)
    cv2.line(wrist, tuple(map(int, e)), tuple(map(int, e + d * width)), 255, int(width * 0.8))
    for a in (-0.35, 0.35):
        r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ d
        cv2.line(wrist, tuple(map(int, e + d * width)), tuple(map(int, e + d * width + r * width * 1.2)), 255, max(6, width // 4))
    canvas[wrist > 0] = metal
    truth |= (m | wrist) > 0


def _finish(canvas, rng):
    """Optics and sensor: a slight blur and noise."""
    img = cv2.GaussianBlur(canvas, (0, 0), 0.8) + rng.normal(0, 3, canvas.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _tissue(rng):
    base = np.array([95, 95, 190], np.float32)
    return base * (1 + 0.2 * _smooth(rng, 60) + 0.08 * _smooth(rng, 12))[..., None]


def _drape(rng, grey=230.0):
    yy, xx = np.mgrid[0:H, 0:W]
    vignette = 1.0 - 0.35 * (((xx - W / 2) / W) ** 2 + ((yy - H / 2) / H) ** 2) * 4
    g = grey * vignette * (1 + 0.06 * _smooth(rng, 40))
    return np.stack([g * 0.99, g, g * 1.01], axis=-1).astype(np.float32)


def _field_stop(canvas):
    """The endoscope's field stop: full light inside a circle of 75 % of the half diagonal, falling
    to nearly black over the next 15 % (the corners)."""
    yy, xx = np.mgrid[0:H, 0:W]
    r = np.hypot(xx - W / 2, yy - H / 2) / np.hypot(W / 2, H / 2)
    return canvas * np.clip(1.0 - (r - 0.75) / 0.15, 0.06, 1.0)[..., None]


def _light_metal_tool(canvas, truth, start, end, width, grey):
    """A dark shaft, then a metal part as bright as the drape (`grey`) with darker rims: only its
    outline differs from the background."""
    s, e = np.array(start, float), np.array(end, float)
    d = (e - s) / np.linalg.norm(e - s)
    shaft = np.zeros((H, W), np.uint8)
    cv2.line(shaft, tuple(map(int, s)), tuple(map(int, e)), 255, width)
    metal = np.zeros((H, W), np.uint8)
    cv2.line(metal, tuple(map(int, e)), tuple(map(int, e + 2.5 * d * width)), 255, int(width * 0.8))
    rim = cv2.morphologyEx(metal, cv2.MORPH_GRADIENT, np.ones((5, 5), np.uint8))
    canvas[shaft > 0] = SHAFT
    canvas[metal > 0] = (grey * 0.98, grey, grey * 1.02)
    canvas[(rim > 0) & (shaft == 0)] = (grey * 0.55,) * 3
    truth |= (shaft | metal) > 0


def scene(kind, seed=0):
    """(image BGR uint8, truth mask bool, prior uint8 0/255: the truth moved by (6, -4) px)."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((H, W), bool)
    canvas = _drape(rng) if kind in ("drape", "grey_drape") else _tissue(rng)
    if kind == "grey_drape":
        canvas = _drape(rng, 150.0)
    if kind == "specular":
        for _ in range(14):
            c = (int(rng.uniform(20, 300)), int(rng.uniform(20, 460)))
            ax = (int(rng.uniform(8, 30)), int(rng.uniform(6, 20)))
            halo = np.zeros((H, W), np.float32)
            cv2.ellipse(halo, c, (ax[0] + 6, ax[1] + 6), rng.uniform(0, 180), 0, 360, 1.0, -1)
            halo = cv2.GaussianBlur(halo, (0, 0), 3)
            canvas = canvas * (1 - halo[..., None]) + halo[..., None] * np.array([225, 228, 240], np.float32)
            cv2.ellipse(canvas, c, ax, rng.uniform(0, 180), 0, 360, (252, 252, 253), -1)
    if kind == "thread":
        pts = np.array([[30, 60], [120, 140], [200, 130], [260, 230], [230, 330], [330, 420], [420, 460]], np.int32)
        cv2.polylines(canvas, [pts], False, (200, 206, 214), 7, cv2.LINE_AA)
    if kind == "pale":
        for c, r in (((120, 120), 60), ((200, 380), 45), ((80, 300), 35)):
            cv2.circle(canvas, c, r, (165, 170, 212), -1, cv2.LINE_AA)
    if kind == "pale_touch":  # pale tissue of saturation below sat_min, under the tool's shaft
        cv2.circle(canvas, (520, 330), 90, (196, 199, 226), -1, cv2.LINE_AA)
    if kind == "vignette_drape":  # a white drape, the light metal as bright as it, the field stop's dark corners
        canvas = _drape(rng, 200.0)
        _light_metal_tool(canvas, truth, (W - 140, H + 20), (330, 200), 44, 200.0)
    else:
        _draw_tool(canvas, truth, (W + 20, H - 60), (390, 230), 40)
    if kind == "second_tool":
        other = np.zeros((H, W), bool)
        _draw_tool(canvas, other, (-20, H - 40), (200, 260), 38)
    if kind == "crossing_tool":  # the other arm's instrument in front of the tracked one, across its shaft
        other = np.zeros((H, W), bool)
        _draw_tool(canvas, other, (-20, 300), (W + 20, 360), 42)
        truth &= ~other
    if kind == "vignette_tissue":  # pale tissue reaching into a dark corner: its chroma falls with the light
        cv2.circle(canvas, (40, 40), 150, (196, 199, 226), -1, cv2.LINE_AA)
    if kind in ("vignette_drape", "vignette_tissue"):
        canvas = _field_stop(canvas)
    prior = np.roll(np.roll(truth.astype(np.uint8) * 255, 6, axis=1), -4, axis=0)
    if kind == "crossing_tool":  # the prior knows nothing of the other instrument
        whole = np.zeros((H, W), bool)
        _draw_tool(np.zeros((H, W, 3), np.float32), whole, (W + 20, H - 60), (390, 230), 40)
        prior = np.roll(np.roll(whole.astype(np.uint8) * 255, 6, axis=1), -4, axis=0)
    return _finish(canvas, rng), truth, prior


def iou(mask, truth):
    m = mask > 0
    return (m & truth).sum() / (m | truth).sum()


@pytest.fixture(scope="module")
def seg():
    """The hsv back-end with this repository's params.yaml options (the shipped defaults)."""
    return make_segmenter("hsv", **stage_settings("segment").options("t"))


@pytest.mark.parametrize("kind", ["tissue", "drape", "grey_drape", "specular", "thread", "pale", "pale_touch"])
def test_colour_model_alone_on_real_failure_modes(seg, kind):
    """Without a prior: a white or grey drape (the saturation mask took 97 % of the image), specular
    highlights, a pale thread and pale tissue (IoU 0.41-0.72 with the saturation mask alone)."""
    img, truth, _ = scene(kind)
    assert iou(seg.segment(img), truth) > 0.9


@pytest.mark.parametrize("kind", ["vignette_tissue", "vignette_drape"])
def test_colour_model_alone_leaves_the_vignette_and_fills_light_metal(seg, kind):
    """Pale tissue in the endoscope's dark corner passed every test of the colour model (IoU 0.79);
    over a white drape the dark corners and the field stop's falloff were taken for tool, and the
    light metal, as bright as the drape, left a hole inside its outline (IoU 0.22). The tool's own
    pixels in the dark corners are lost (IoU 0.93, 0.89)."""
    img, truth, _ = scene(kind)
    assert iou(seg.segment(img), truth) > 0.85


def test_prior_cuts_a_crossing_instrument_out(seg):
    """The other arm's instrument crosses the tracked tool in front of it, and the colour mask is
    one blob of both: the part of the crossing shaft within the prior's reach went with the tool
    (IoU 0.62); its band is cut out."""
    img, truth, prior = scene("crossing_tool")
    assert iou(seg.segment(img, "left", 0, prior=prior), truth) > 0.9


@pytest.mark.parametrize("kind", ["tissue", "drape", "grey_drape", "specular", "thread", "pale", "second_tool"])
def test_prior_keeps_the_tracked_tool_only(seg, kind):
    """With a prior 7 px off the tool: every scene, including a second grey instrument elsewhere
    (IoU 0.55 without the prior: both tools are grey)."""
    img, truth, prior = scene(kind)
    assert iou(seg.segment(img, "left", 0, prior=prior), truth) > 0.93


def _moved(mask, dx, dy):
    """A uint8 0/255 copy of a bool mask moved by (dx, dy) px, zeros where it uncovers the image."""
    out = np.zeros((H, W), np.uint8)
    src = mask[max(0, -dy):H - max(0, dy), max(0, -dx):W - max(0, dx)]
    out[max(0, dy):max(0, dy) + src.shape[0], max(0, dx):max(0, dx) + src.shape[1]] = np.where(src, 255, 0)
    return out


@pytest.mark.parametrize("kind", ["tissue", "drape", "second_tool"])
@pytest.mark.parametrize("dx, dy", [(-80, 30), (60, -70)])
def test_prior_off_by_a_real_hand_eye_error_still_gives_the_tool(seg, kind, dx, dy):
    """A prior 85-90 px off the tool (a hand-eye error of 10 mm at 10 cm): it is moved onto the tool first."""
    img, truth, _ = scene(kind)
    assert iou(seg.segment(img, "left", 0, prior=_moved(truth, dx, dy)), truth) > 0.9


def test_align_prior_is_not_won_by_a_blob_larger_than_the_tool():
    """A drape-like blob filling the left half of the mask: a shift onto it would cover the prior too."""
    _, truth, _ = scene("tissue")
    mask = np.where(truth, 255, 0).astype(np.uint8)
    mask[:, :W // 2] = 255
    dx, dy = align_prior(mask, _moved(truth, -100, 40), 150, (12, 50))
    assert abs(dx - 100) <= 4 and abs(dy + 40) <= 4


def test_prior_shape_and_empty_prior(seg):
    img, _, prior = scene("tissue")
    assert seg.segment(img, prior=np.zeros_like(prior)).max() == 0  # the tool is predicted out of view
    with pytest.raises(InputError, match="segment prior"):
        seg.segment(img, prior=prior[:, :-1])


def test_sam2_prompt_box_is_the_grown_prior_inside_the_image():
    m = np.zeros((40, 50), np.uint8)
    m[10:20, 30:45] = 255
    assert prompt_box(m, 8).tolist() == [22, 2, 49, 27]
    assert prompt_box(np.zeros_like(m), 8) is None


@pytest.mark.parametrize("radius", [60, 120])
def test_prior_keeps_a_tool_joined_to_a_large_blob(radius):
    """A tool whose colour blob runs into a large round one (gauze, a drape patch) at its tip: the
    blob's share inside the prior is of its part within the prior's reach (measured on the whole
    blob the tool went with it: nothing was kept), and a compact blob is no crossing instrument,
    whose band would cut the tool."""
    from dvrkds.vision.colour import disk
    from dvrkds.vision.prior import apply_prior

    hsv = np.zeros((H, W, 3), np.uint8)
    hsv[..., 2] = 120
    prior = np.zeros((H, W), np.uint8)
    cv2.line(prior, (0, 240), (300, 240), 255, 30)
    mask = prior.copy()
    cv2.circle(mask, (300, 240), radius, 255, -1)
    out = apply_prior(hsv[..., 1], hsv[..., 2], mask, prior > 0, 25, 0.0, 0.2, 0.0, 300, disk(5), disk(5))
    assert cv2.countNonZero(cv2.bitwise_and(out, prior)) == cv2.countNonZero(prior)


@pytest.mark.parametrize("width, k", [(1280, 2), (1921, 3)])
def test_a_wide_image_is_segmented_at_the_least_reduction_within_max_width(width, k, monkeypatch):
    """HD frames are segmented at 1/k size (k the least with W // k <= max_width) and the mask comes
    back at full size, as good as at SD."""
    from dvrkds.vision import segmentation

    img, truth, prior = scene("specular")
    big = cv2.resize(img, (width, width * 3 // 4), interpolation=cv2.INTER_LINEAR)
    big_truth = cv2.resize(truth.astype(np.uint8), (width, width * 3 // 4), interpolation=cv2.INTER_NEAREST) > 0
    big_prior = cv2.resize(prior, (width, width * 3 // 4), interpolation=cv2.INTER_NEAREST)
    widths = []
    inner = segmentation.HsvSegmenter._segment
    monkeypatch.setattr(segmentation.HsvSegmenter, "_segment", lambda self, im, p: widths.append(im.shape[1]) or inner(self, im, p))
    hd = make_segmenter("hsv", **dict(stage_settings("segment").options("t"), max_width=640))
    for p in (None, big_prior):
        m = hd.segment(big, prior=p)
        assert m.shape == big.shape[:2] and iou(m, big_truth) > 0.9
    assert widths == [width // k] * 2


def test_the_colour_veto_samples_the_background_beyond_the_region():
    """prior_bg_ratio: a drape-coloured patch inside the prior's region goes when that colour is the
    background's out to the crossing reach (a drape 45-80 px from the tool); sampled only in the thin
    ring of the region's own distance box (3 px), the background did not hold it and the patch stayed."""
    from dvrkds.vision.colour import disk
    from dvrkds.vision.prior import apply_prior

    s, v = np.full((H, W), 150, np.uint8), np.full((H, W), 150, np.uint8)  # saturated tissue
    prior = np.zeros((H, W), np.uint8)
    cv2.line(prior, (0, 240), (400, 240), 255, 40)
    s[prior > 0], v[prior > 0] = 20, 50  # the tool
    far = np.zeros((H, W), np.uint8)
    cv2.line(far, (0, 150), (400, 150), 255, 30)
    s[far > 0], v[far > 0] = 10, 230  # the drape, beyond the region
    patch = np.zeros((H, W), np.uint8)
    cv2.rectangle(patch, (100, 255), (300, 280), 255, -1)
    beside = (patch > 0) & (prior == 0)
    s[beside], v[beside] = 10, 230  # the same drape colour next to the tool, inside the region
    mask = np.where((s < 40) & (far == 0), 255, 0).astype(np.uint8)
    out = apply_prior(s, v, mask, prior > 0, 25, 0.0, 0.2, 4.0, 300, disk(5), disk(5))
    kept = cv2.countNonZero(cv2.bitwise_and(out, np.where(beside, 255, 0).astype(np.uint8)))
    assert kept < 0.3 * int(beside.sum())
    assert cv2.countNonZero(cv2.bitwise_and(out, prior)) > 0.95 * cv2.countNonZero(prior)
