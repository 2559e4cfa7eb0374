"""Contact sheet: key frames of every gesture for a few participants, as stick figures with hands.

Each cell shows one take: the upper body seen from the front (as the robot sees it, the
participant's left on the image right) with a ghost of the frame a quarter stroke later, the
wrist paths over the whole take, and a side view (participant facing right). The top-right
corner of each view magnifies the hand that moves most (thumb orange, index green, middle
yellow-brown, ring purple, little finger dark blue).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from sg.core import skeleton as sk
from sim.motion.gestures import GESTURES, perform
from sim.motion.participants import Participant
from sim.motion.recording import Recording

VIEW_W, VIEW_H = 200, 240
LABEL_W, HEADER_H = 120, 34
_BODY_EDGES = ((5, 6), (5, 7), (7, 9), (6, 8), (8, 10), (5, 11), (6, 12), (11, 12), (11, 13), (13, 15),
               (12, 14), (14, 16), (0, 1), (0, 2), (1, 3), (2, 4))
_LEFT_COLOUR, _RIGHT_COLOUR, _MID_COLOUR = (40, 90, 220), (220, 80, 40), (90, 90, 90)   # BGR
# Limbs coloured by side (the subject's left red, right blue); trunk and head grey.
_EDGE_COLOURS = {edge: _LEFT_COLOUR for edge in ((5, 7), (7, 9), (11, 13), (13, 15))} | {
    edge: _RIGHT_COLOUR for edge in ((6, 8), (8, 10), (12, 14), (14, 16))}
_FINGER_COLOURS = ((60, 160, 255), (60, 200, 60), (200, 160, 40), (200, 60, 160), (160, 60, 60))


def _project(points: np.ndarray, view: str, top: float) -> np.ndarray:
    """Orthographic pixels of (N, 3) points: 'front' looks along -x, 'side' along +y."""
    horizontal = points[:, 1] if view == "front" else points[:, 0]
    scale = VIEW_H / 1.15
    u = VIEW_W / 2 + horizontal * scale
    v = (top + 0.08 - points[:, 2]) * scale
    return np.stack([u, v], -1)


def _draw_pose(canvas: np.ndarray, joints: np.ndarray, view: str, top: float, ghost: bool = False) -> None:
    px = _project(joints, view, top)
    fade = (lambda c: tuple(int(200 + 0.2 * (x - 200)) for x in c)) if ghost else (lambda c: c)
    thick = 1 if ghost else 2

    def line(a: int, b: int, colour: tuple[int, int, int], width: int = thick) -> None:
        pa, pb = px[a], px[b]
        cv2.line(canvas, (int(round(pa[0])), int(round(pa[1]))), (int(round(pb[0])), int(round(pb[1]))),
                 fade(colour), width, cv2.LINE_AA)

    for a, b in _BODY_EDGES:
        line(a, b, _EDGE_COLOURS.get((a, b), _MID_COLOUR))
    for offset in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET):
        for j, parent in enumerate(sk.HAND21_PARENTS):
            if parent >= 0:
                line(offset + parent, offset + j, _FINGER_COLOURS[(j - 1) // 4], 1)
    if not ghost:
        for k in range(sk.FACE.start, sk.FACE.stop):
            cv2.circle(canvas, (int(round(px[k, 0])), int(round(px[k, 1]))), 1, (120, 120, 120), -1, cv2.LINE_AA)


def _draw_hand_inset(canvas: np.ndarray, joints: np.ndarray, frame: int, view: str, size: int = 76) -> None:
    """Magnify the hand that moves most, in the corner of the view, so finger shapes can be judged."""
    travel = [np.ptp(joints[:, w], axis=0).sum() for w in (sk.LEFT_WRIST, sk.RIGHT_WRIST)]
    offset = sk.LEFT_HAND_OFFSET if travel[0] > travel[1] else sk.RIGHT_HAND_OFFSET
    hand = joints[frame, offset:offset + 21]
    horizontal = hand[:, 1] if view == "front" else hand[:, 0]
    scale = size / 0.26
    u = size / 2 + (horizontal - horizontal.mean()) * scale
    v = size / 2 - (hand[:, 2] - hand[:, 2].mean()) * scale
    x0, y0 = canvas.shape[1] - size - 2, 2
    cv2.rectangle(canvas, (x0, y0), (x0 + size, y0 + size), (215, 215, 215), 1)
    for j, parent in enumerate(sk.HAND21_PARENTS):
        if parent >= 0:
            a = (int(round(x0 + u[parent])), int(round(y0 + v[parent])))
            b = (int(round(x0 + u[j])), int(round(y0 + v[j])))
            cv2.line(canvas, a, b, _FINGER_COLOURS[(j - 1) // 4], 1, cv2.LINE_AA)


def draw_take(rec: Recording) -> np.ndarray:
    """One cell (VIEW_H, 2 * VIEW_W, 3) BGR: front view with wrist paths and ghost, then side view."""
    joints = rec.joints.astype(np.float64)
    top = float(joints[:, :, 2].max())
    start, end = (rec.phases[0] if len(rec.phases) else (0.0, rec.duration))
    key = min(int(round(0.5 * (start + end) * rec.fps)), rec.num_frames - 1)
    ghost = min(int(round((0.5 * start + 0.5 * end + 0.25 * (end - start)) * rec.fps)), rec.num_frames - 1)
    cell = np.full((VIEW_H, 2 * VIEW_W, 3), 255, np.uint8)
    for v, view in enumerate(("front", "side")):
        canvas = cell[:, v * VIEW_W:(v + 1) * VIEW_W]
        for wrist, colour in ((sk.LEFT_WRIST, _LEFT_COLOUR), (sk.RIGHT_WRIST, _RIGHT_COLOUR)):
            path = _project(joints[:, wrist], view, top).round().astype(np.int32)
            cv2.polylines(canvas, [path], False, tuple(int(200 + 0.25 * (c - 200)) for c in colour), 1, cv2.LINE_AA)
        _draw_pose(canvas, joints[ghost], view, top, ghost=True)
        _draw_pose(canvas, joints[key], view, top)
        _draw_hand_inset(canvas, joints, key, view)
        cv2.putText(canvas, view, (4, VIEW_H - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (150, 150, 150), 1, cv2.LINE_AA)
    cv2.line(cell, (VIEW_W, 0), (VIEW_W, VIEW_H), (225, 225, 225), 1)
    return cell


def contact_sheet(participants: Sequence[Participant], gestures: Sequence[str] = GESTURES, take: int = 0) -> np.ndarray:
    """The whole sheet as a BGR image: one row per gesture, one column per participant."""
    width = LABEL_W + len(participants) * 2 * VIEW_W
    height = HEADER_H + len(gestures) * VIEW_H
    sheet = np.full((height, width, 3), 255, np.uint8)
    for c, person in enumerate(participants):
        x = LABEL_W + c * 2 * VIEW_W
        text = f"{person.participant_id}  {person.stature_m:.2f} m  {person.handedness}-handed"
        cv2.putText(sheet, text, (x + 8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for r, gesture in enumerate(gestures):
        y = HEADER_H + r * VIEW_H
        cv2.putText(sheet, gesture, (8, y + VIEW_H // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(sheet, (0, y), (width, y), (200, 200, 200), 1)
        for c, person in enumerate(participants):
            x = LABEL_W + c * 2 * VIEW_W
            sheet[y:y + VIEW_H, x:x + 2 * VIEW_W] = draw_take(perform(person, gesture, take))
    return sheet


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write a BGR image as PNG atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "wb") as handle:
        handle.write(encoded.tobytes())
    os.replace(tmp, path)
    return path
