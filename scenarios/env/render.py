"""Drawing for ``render_mode="rgb_array"``: overlays on the robot camera, or a synthetic panel."""

from __future__ import annotations

import math

import cv2
import numpy as np

PANEL_SIZE = (640, 480)  # (width, height), the head camera's size
_WHITE, _GREY, _GREEN, _RED, _AMBER = (235, 235, 235), (120, 120, 120), (60, 200, 90), (230, 60, 50), (240, 180, 40)


def _text(img: np.ndarray, text: str, xy: tuple[int, int], color=_WHITE, scale: float = 0.45) -> None:
    cv2.putText(img, text, xy, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


def _shade(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, alpha: float = 0.6) -> None:
    """Darken a rectangle so text drawn on the camera image stays readable."""
    h, w = img.shape[:2]
    x0, x1, y0, y1 = max(x0, 0), min(x1, w), max(y0, 0), min(y1, h)
    if x1 > x0 and y1 > y0:
        img[y0:y1, x0:x1] = (img[y0:y1, x0:x1] * (1.0 - alpha)).astype(np.uint8)


def _status_lines(session) -> list[tuple[str, tuple[int, int, int]]]:
    tr = session.trial
    robot = session.robot_state()
    person = session.target_person()
    lines = [
        (f"t {session.t:5.2f} s  trial {tr.info.index}  {tr.info.participant}  gesture {tr.info.gesture}"
         f"  -> expect {tr.expected.value}", _WHITE),
        (f"robot {robot.behavior.value}{' busy' if robot.busy else ''}{' moving' if robot.moving else ''}"
         f"  first action {tr.first.value if tr.first else '-'}", _WHITE),
    ]
    if person is not None:
        d = f"{person.distance:.2f} m" if math.isfinite(person.distance) else "?"
        lines.append((f"person {person.track_id}  distance {d}  face {'yes' if person.face_present else 'no'}"
                      f" ({person.face_score:.2f})", _WHITE))
    else:
        lines.append(("no person in view", _GREY))
    if tr.violations:
        lines.append(("SAFETY: " + ", ".join(tr.violations), _RED))
    elif tr.outcome:
        lines.append((f"outcome: {tr.outcome}", _GREEN if tr.outcome == "correct" else _AMBER))
    return lines


def _probability_bars(img: np.ndarray, session, classes: tuple[str, ...], top: int,
                      x0: int = 130, width: int = 300, row: int = 22) -> None:
    person = session.target_person()
    pred = person.prediction if person is not None else None
    for k, name in enumerate(classes):
        y = top + k * row
        p = float(pred.fused[k]) if pred is not None else 0.0
        _text(img, name, (10, y + 14), _WHITE if pred is not None and k == pred.top else _GREY)
        cv2.rectangle(img, (x0, y + 3), (x0 + width, y + row - 5), (60, 60, 60), 1)
        color = _GREEN if p >= 0.7 else _AMBER
        cv2.rectangle(img, (x0, y + 3), (x0 + int(width * p), y + row - 5), color, -1)
        _text(img, f"{p:.2f}", (x0 + width + 8, y + 14))
    x_thr = x0 + int(width * 0.7)
    cv2.line(img, (x_thr, top), (x_thr, top + row * len(classes)), _RED, 1)
    if pred is not None:
        t1, t2, t3 = pred.u_terms
        _text(img, f"u {pred.u:.2f} (H {t1:.2f}, D {t2:.2f}, 1-c {t3:.2f})", (10, top + row * len(classes) + 16))


def draw_panel(session, classes: tuple[str, ...]) -> np.ndarray:
    """A synthetic overlay panel for fast mode: state, probabilities, u, robot, outcome."""
    w, h = PANEL_SIZE
    img = np.full((h, w, 3), 24, np.uint8)
    if session.trial is None:
        _text(img, "no trial has run yet", (10, 22), _GREY)
        return img
    for i, (line, color) in enumerate(_status_lines(session)):
        _text(img, line, (10, 22 + 20 * i), color, 0.5)
    _probability_bars(img, session, classes, top=110)
    # Robot-person gap along the approach line, with the social-distance limit.
    y, x0, x1 = h - 30, 40, w - 40
    d = session.backend.person_distance(0)
    scale = (x1 - x0) / 4.0
    cv2.line(img, (x0, y), (x1, y), _GREY, 1)
    px = int(x0 + min(max(d, 0.0), 4.0) * scale) if math.isfinite(d) else x1
    cv2.circle(img, (x0, y), 8, _AMBER, -1)
    cv2.circle(img, (px, y), 8, _WHITE, -1)
    cv2.line(img, (px - int(scale), y - 12), (px - int(scale), y + 12), _RED, 1)
    _text(img, f"robot - person {d:.2f} m (red: 1.0 m)", (x0, y - 16))
    return img


def draw_camera_overlay(image: np.ndarray, session, classes: tuple[str, ...]) -> np.ndarray:
    """The robot camera image with boxes, the target's class probabilities and the state text."""
    img = np.array(image, dtype=np.uint8, copy=True)
    if session.trial is None:
        return img
    for p in session.people:
        x0, y0, x1, y1 = (int(round(v)) for v in p.xyxy)
        color = _GREEN if p.track_id == session.target else _GREY
        cv2.rectangle(img, (x0, y0), (x1, y1), color, 2)
        label = p.prediction.label if p.prediction is not None else "..."
        _text(img, f"#{p.track_id} {label}", (x0, max(y0 - 6, 12)), color)
    lines = _status_lines(session)
    _shade(img, 0, 0, img.shape[1], 10 + 18 * len(lines))
    for i, (line, color) in enumerate(lines):
        _text(img, line, (8, 18 + 18 * i), color)
    top = max(img.shape[0] - 20 * len(classes) - 26, 90)
    _shade(img, 0, top - 4, 250, img.shape[0])
    _probability_bars(img, session, classes, top=top, x0=105, width=100, row=20)
    return img
