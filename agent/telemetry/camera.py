"""The agent's camera picture in its telemetry: a JPEG of the frame the ball detector
just processed, with the detected ball drawn on it, at a low rate.

Why: bringing a robot up means tuning the colour thresholds and checking the
calibration's range, and that is done by looking at what the camera sees
(issue 14). ``platoon-probe camera --viewer`` shows it on the bench; this shows
it in the running agent's own recording or live stream, next to its errors.

Why it looks like this:

* JPEG (Rerun's ``EncodedImage``), downscaled to ``image_max_width``: a raw
  1280x720 frame is 2.7 MB, its 640-wide JPEG some 30 KB, so 2 Hz stays near the
  size of the follower's own series (measured in docs/telemetry.md).
* The encoding runs on the telemetry writer thread, never on the camera's
  detect thread nor the control loop; the caller only copies the admitted frame.
* The detection is an ``Ellipses2D`` child of the image (``.../image/ball``):
  green with range and bearing when accepted, red with the reason when rejected,
  cleared when no blob was found, so the picture says what the detector decided.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.extras import lazy

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy("cv2")  # a ball camera needs OpenCV anyway (the `opencv` extra)

ACCEPTED_RGB = (0, 220, 0)
REJECTED_RGB = (230, 0, 0)


def image_path(robot_path: str) -> str:
    """Entity of a robot's camera picture (its overlay is ``<path>/ball``)."""
    return f"camera/{robot_path}/image"


def encode_jpeg(frame: np.ndarray, max_width: int, quality: int) -> tuple[bytes, float]:
    """The BGR (or grey) ``frame`` as JPEG bytes, at most ``max_width`` wide, and the
    scale applied (1.0 when not downscaled)."""
    h, w = frame.shape[:2]
    scale = 1.0
    if w > max_width:
        scale = max_width / w
        size = (max_width, max(1, round(h * scale)))
        frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", frame, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes(), scale


def ball_overlay(rr: Any, obs: Any, scale: float) -> Any:
    """The detector's verdict drawn on the picture: an ``Ellipses2D`` (or a ``Clear``
    when the frame held no candidate blob). ``obs`` is a BallObservation or None."""
    if obs is None:
        return rr.Clear(recursive=False)
    ok = bool(obs.accepted)
    label = (
        f"{obs.range_m:.2f} m, {math.degrees(obs.bearing_rad):+.1f} deg"
        if ok
        else f"rejected: {obs.rejection}"
    )
    r = float(obs.radius_px) * scale
    return rr.Ellipses2D(
        centers=[[float(obs.u_px) * scale, float(obs.v_px) * scale]],
        half_sizes=[[r, r]],
        colors=[ACCEPTED_RGB if ok else REJECTED_RGB],
        labels=[label],
    )
