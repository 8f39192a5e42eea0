"""The HSV back-end when saturated occluders dominate the saturation histogram (a ring held close
to the camera over a moderately saturated pegboard): the tool, not the board, is segmented."""

import cv2
import numpy as np

from dvrkds.vision.segmentation import HsvSegmenter


def test_large_saturated_occluder_does_not_turn_the_board_into_tool():
    h, w = 480, 640
    tool_bgr = (150, 152, 155)
    img = np.full((h, w, 3), (110, 170, 100), np.uint8)  # BGR pegboard green, saturation ~105
    cv2.circle(img, (320, 200), 150, (20, 200, 240), 70)  # a big yellow ring near the camera
    cv2.rectangle(img, (280, 220), (360, 480), tool_bgr, -1)  # grey instrument
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    otsu, _ = cv2.threshold(hsv[..., 1], 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    assert otsu >= hsv[5, 5, 1]  # one Otsu split would put the board with the tool
    mask = HsvSegmenter(sat_min=40, sat_max=120, edge_chroma=0.0).segment(img) > 0
    truth = np.all(img == tool_bgr, axis=-1)
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.95, iou
