"""``ros2_image``: a ROS 2 camera topic (``sensor_msgs/msg/Image`` or ``CompressedImage``)
into the same ball detector as the USB camera (``drivers/camera``).

It is a :class:`~drivers.camera.driver.BallCamera` whose frames come from a Zenoh
subscriber instead of a V4L2 grabber: the detector, calibration, mount pose, the
``max_age_s`` staleness and the drop-the-older-frame policy are the camera driver's.
Frames must have the calibration's size (``width`` x ``height``); others are counted as
``size_mismatches`` and give no detection. Encodings: ``bgr8``, ``rgb8``, ``mono8``
(Image), any format OpenCV decodes (CompressedImage: jpeg, png).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from drivers.base import DriverConfigError
from drivers.camera.driver import BallCamera, BallCameraConfig
from drivers.ros2.driver import Ros2BaseConfig, _Ros2Endpoint, _typestore

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"


@dataclass
class Ros2ImageConfig(BallCameraConfig):
    source: str = "ros2"
    ros: Ros2BaseConfig = field(default_factory=Ros2BaseConfig)
    image_topic: str = "oakd/rgb/preview/image_raw"
    compressed: bool = False

    def validate(self) -> None:
        super().validate()
        try:
            self.ros.validate()
        except DriverConfigError as exc:
            raise exc.within("ros") from None
        if not self.image_topic or "//" in self.image_topic:
            raise DriverConfigError("image_topic", "must be a ROS 2 topic name")


def image_to_bgr(m: Any) -> np.ndarray:
    """A decoded sensor_msgs/msg/Image as a BGR uint8 array (ValueError if unsupported)."""
    ch = {"bgr8": 3, "rgb8": 3, "mono8": 1}.get(m.encoding)
    if ch is None:
        raise ValueError(f"encoding {m.encoding!r} not supported")
    h, w, step = int(m.height), int(m.width), int(m.step)
    data = np.asarray(m.data, dtype=np.uint8)
    if step < w * ch or len(data) < h * step:
        raise ValueError("image smaller than height x step")
    img = data[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    if m.encoding == "rgb8":
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if m.encoding == "mono8":
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return np.ascontiguousarray(img)


class Ros2ImageCamera(BallCamera):
    config_type = Ros2ImageConfig

    def _open(self) -> None:
        import threading

        cfg: Ros2ImageConfig = self._cfg  # type: ignore[assignment]
        ts = _typestore()
        ros_type = COMPRESSED if cfg.compressed else IMAGE
        self._ep = _Ros2Endpoint(cfg.ros, "platoon_ros2_image")

        def on_image(payload: bytes) -> None:
            m = ts.deserialize_cdr(payload, ros_type)
            if cfg.compressed:
                frame = cv2.imdecode(np.asarray(m.data, dtype=np.uint8), cv2.IMREAD_COLOR)
                if frame is None:
                    raise ValueError("undecodable CompressedImage")
            else:
                frame = image_to_bgr(m)
            self._publish_frame(frame)

        self._threads = [threading.Thread(target=self._process, name="ball-detect", daemon=True)]
        self._threads[0].start()
        self._ep.subscribe(cfg.ros.topic(cfg.image_topic), ros_type, on_image)

    def _shutdown(self) -> None:
        ep = getattr(self, "_ep", None)
        if ep is not None:
            ep.close()
        super()._shutdown()
