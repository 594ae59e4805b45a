"""A scan's points as the LiDAR driver's own integers, when that is exact.

A real LiDAR reports integers: an RPLIDAR node is a q6 angle code (1/64 deg)
and a q2 distance code (1/4 mm), an LD06/LD19 packet millimetres. The driver
turns them into body-frame float64 points with one formula
(:func:`drivers.scan_config.body_points`)::

    phi = mount_yaw + sign * radians(angle_code / angle_div)
    r   = distance_code / dist_div / 1000.0
    p   = (mount_x + r cos phi, mount_y + r sin phi)

(RPLIDAR: ``angle_div`` 64, ``dist_div`` 4, ``sign`` -1: clockwise). So a
scan the driver produced is, exactly, two small integers a beam under a
formula the log names: 4 B a beam instead of 16. :func:`quantise` inverts the
formula (atan2, hypot, rounding), recomputes the points from the integers with
the very operations above and keeps the integers only when every element comes
back bit for bit; otherwise (the sim's float noise, a filtered or transformed
scan, one element off) it returns None and the log stores the floats as
before. Lossless either way.

The decoder recomputes the floats with numpy's ``cos``/``sin`` on the
machine that reads the log; a CRC-32 of the original float64 bytes is stored
with the integers, so a reader whose ``cos`` differs by an ulp from the
recorder's says so (:class:`ValueError`) instead of replaying other inputs.

Only the RPLIDAR's formula is tried: an LD06/LD19 interpolates its 12 angles
per packet between two centi-degree codes, so its angles are not integers per
beam (its ranges are; not done).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

ANGLE_Q6_LIMIT = 360 * 64
"""drivers.rplidar.protocol's angle range: a device never reports >= 360 deg."""


@dataclass(frozen=True)
class Formula:
    """One driver's integer-to-point formula at one mount (see the module docstring)."""

    name: str
    angle_div: float
    dist_div: float
    sign: float
    mount_x: float = 0.0
    mount_y: float = 0.0
    mount_yaw: float = 0.0

    def spec(self) -> list[Any]:
        """As the log stores it (JSON)."""
        return [
            self.name,
            self.angle_div,
            self.dist_div,
            self.sign,
            self.mount_x,
            self.mount_y,
            self.mount_yaw,
        ]

    @classmethod
    def of_spec(cls, spec: list[Any]) -> Formula:
        name, ad, dd, sign, mx, my, yaw = spec
        return cls(str(name), float(ad), float(dd), float(sign), float(mx), float(my), float(yaw))

    def points(self, angle_code: np.ndarray, dist_code: np.ndarray) -> np.ndarray:
        """The driver's float64 points of these integer codes: the operations of
        ``drivers.scan_config.body_points`` in its order (a test checks the bits
        against the driver's own output)."""
        angle_deg = angle_code.astype(np.float64) / self.angle_div
        dist_mm = dist_code.astype(np.float64) / self.dist_div
        phi = self.mount_yaw + self.sign * np.radians(angle_deg)
        r = dist_mm / 1000.0
        pts = np.empty((r.size, 2))
        pts[:, 0] = self.mount_x + r * np.cos(phi)
        pts[:, 1] = self.mount_y + r * np.sin(phi)
        return pts


def rplidar(mount_x: float = 0.0, mount_y: float = 0.0, mount_yaw: float = 0.0) -> Formula:
    """RPLIDAR nodes (``protocol.decode_node``: q6 angle, q2 distance; clockwise)."""
    return Formula("rplidar", 64.0, 4.0, -1.0, mount_x, mount_y, mount_yaw)


def formulas_of(config: Mapping[str, Any]) -> list[Formula]:
    """The formulas worth trying for a robot config (as the log header keeps it):
    its RPLIDAR's at its mount; with no lidar section, an RPLIDAR at the origin
    (a failed try costs ~20 us a scan, on the writer thread)."""
    lidar = (config.get("drivers") or {}).get("lidar") or {}
    kind = lidar.get("type")
    if kind == "rplidar":
        m = [float(lidar.get(k, 0.0)) for k in ("mount_x", "mount_y", "mount_yaw")]
        return [rplidar(*m)]
    if kind in (None, ""):
        return [rplidar()]
    return []


def _small(a: np.ndarray) -> np.ndarray:
    """``a`` (int64) in the narrowest little-endian type that holds it."""
    for t in ("<u1", "<u2", "<i2", "<i4"):
        info = np.iinfo(t)
        if a.size == 0 or (a.min() >= info.min and a.max() <= info.max):
            return a.astype(t)
    return a.astype("<i8")


def _zigzag(a: np.ndarray) -> np.ndarray:
    return (a << 1) ^ (a >> 63)


def _unzigzag(a: np.ndarray) -> np.ndarray:
    return (a >> 1) ^ -(a & 1)


def _planes(a: np.ndarray) -> bytes:
    return a.view(np.uint8).reshape(-1, a.itemsize).T.tobytes()


def _unplanes(data: bytes | memoryview, dtype: str, n: int) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    raw = np.frombuffer(data, dtype=np.uint8, count=n * size).reshape(size, n)
    return np.ascontiguousarray(raw.T).view(dtype).reshape(n)


def quantise(points: np.ndarray, formulas: list[Formula]) -> tuple[list[Any], bytes] | None:
    """``points`` (N, 2) float64 as the first formula's integer codes that give
    them back bit for bit: (the JSON spec, the blob), or None.

    The blob: the angle codes' deltas (the first from 0; zigzag), then the
    distance codes, each in its narrowest integer type, byte-planed. A
    sweep's angle steps are nearly constant, so they deflate to almost nothing;
    the distances keep their own noise."""
    p = np.ascontiguousarray(points, dtype="<f8")
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] == 0 or not np.isfinite(p).all():
        return None
    for f in formulas:
        dx, dy = p[:, 0] - f.mount_x, p[:, 1] - f.mount_y
        dist = np.rint(np.hypot(dx, dy) * (1000.0 * f.dist_div))
        deg = np.degrees(f.sign * (np.arctan2(dy, dx) - f.mount_yaw)) % 360.0
        ang = np.rint(deg * f.angle_div) % (360.0 * f.angle_div)
        if dist.max() > 2**31 or dist.min() < 0:
            continue
        ai, di = ang.astype(np.int64), dist.astype(np.int64)
        if f.points(ai, di).tobytes() != p.tobytes():
            continue
        da = _small(_zigzag(np.diff(ai, prepend=0)))
        dd = _small(di)
        spec = [f.spec(), da.dtype.str[1:], dd.dtype.str[1:], zlib.crc32(p.tobytes())]
        return spec, _planes(da) + _planes(dd)
    return None


def dequantise(spec: list[Any], n: int, blob: bytes | memoryview) -> np.ndarray:
    """The (n, 2) float64 points of :func:`quantise`'s spec and blob; raises
    ValueError when they are not the recorded bits (this machine's cos/sin)."""
    fspec, ta, td, crc = spec
    f = Formula.of_spec(fspec)
    na = n * np.dtype("<" + ta).itemsize
    da = _unplanes(blob[:na], "<" + ta, n).astype(np.int64)
    di = _unplanes(blob[na:], "<" + td, n).astype(np.int64)
    pts = f.points(np.cumsum(_unzigzag(da)), di)
    if zlib.crc32(pts.tobytes()) != crc:
        raise ValueError(
            f"a {f.name} scan's points recomputed from its integer codes are not the "
            "recorded bits (this machine's cos/sin differ from the recorder's)"
        )
    return pts


def blob_size(spec: list[Any], n: int) -> int:
    _, ta, td, _ = spec
    return n * (np.dtype("<" + ta).itemsize + np.dtype("<" + td).itemsize)
