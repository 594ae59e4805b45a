"""``platoon-probe motor|lidar|camera --config ROBOT.yaml``: bench-check one device.

The first thing to run on a freshly wired robot, before ``platoon-agent``: it
reads the *same* robot YAML the agent will run with (so a wrong port or baud
shows here, not at the first control tick), builds that one device's config
exactly as the agent does (:func:`agent.core.sections.load_driver_config`)
and runs the matching bench check of ``drivers/probe_*.py``. None of them
commands motion.

Exit status: 0 the device answered as expected; 1 the device check failed (the
last line on stderr says why, e.g. ``port missing: /dev/amigobot``); 2 a bad
configuration (the config loader's one-line error) or a device type that has
no bench check.

The camera check also compares ``controller.beta_con`` with the bearing at
which the camera can still range the ball at the closest allowed distance
(:func:`camera_bearing_limit`): the hard bound the controller guarantees is only
worth something if the predecessor is still in view there (docs/camera.md).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from agent.core.cliargs import OneLineParser, add_config_args
from agent.core.schema import ConfigError

EXIT_OK = 0
EXIT_DEVICE_FAILED = 1
EXIT_BAD_CONFIG = 2

DEVICES = ("motor", "lidar", "camera")

# (section, driver type) -> name of the bench check in drivers/probe_*.py
PROBES: dict[tuple[str, str], str] = {
    ("motor", "arcos"): "motor",
    ("motor", "odrive"): "motor_odrive",
    ("lidar", "rplidar"): "lidar",
    ("lidar", "ldlidar"): "lidar_ldlidar",
    ("camera", "ball"): "camera",
}


def camera_bearing_limit(calib: Any, ball_radius_m: float, d_min: float, margin_px: float) -> float:
    """Largest |bearing| (rad) at which a ball at range ``d_min`` is wholly in the image.

    The detector ranges a ball only when its blob stays ``margin_px`` away from
    the image border (a cut ball has an unknown size). The edge column at the
    image's centre row is undistorted through the calibration, giving the
    half field of view on each side; the ball's angular radius asin(R / d) must
    fit inside it. The smaller side wins (the principal point is rarely centred).
    """
    if not (ball_radius_m > 0 and d_min > ball_radius_m):
        return 0.0
    import cv2

    edge = np.array(
        [[[margin_px, calib.cy]], [[calib.width - 1 - margin_px, calib.cy]]], dtype=np.float64
    )
    norm = cv2.undistortPoints(edge, calib.K, calib.dist).reshape(-1, 2)
    half_fov = float(np.min(np.arctan(np.abs(norm[:, 0]))))
    return max(0.0, half_fov - math.asin(ball_radius_m / d_min))


Out = Callable[[str], None]


def _run_motor(dcfg: Any, seconds: float, out: Out, _robot: Any, _calib: Any) -> int:
    from drivers.arcos.probe import probe_motor

    return probe_motor(dcfg, seconds, out)


def _run_motor_odrive(dcfg: Any, seconds: float, out: Out, _robot: Any, _calib: Any) -> int:
    from drivers.odrive.probe import probe_motor

    return probe_motor(dcfg, seconds, out)


def _with_scan_viewer(
    probe: Callable[..., int], dcfg: Any, seconds: float, out: Out, viewer_port: int | None
) -> int:
    """Run a lidar ``probe``; with ``--viewer``, every scan it reads also goes to Rerun."""
    if viewer_port is None:
        return probe(dcfg, seconds, out)
    show = ScanViewer(viewer_port)
    try:
        return probe(dcfg, seconds, out, scan_hook=show)
    finally:
        show.close()


def _run_lidar(
    dcfg: Any, seconds: float, out: Out, _robot: Any, _calib: Any, viewer_port: int | None = None
) -> int:
    from drivers.rplidar.probe import probe_lidar

    return _with_scan_viewer(probe_lidar, dcfg, seconds, out, viewer_port)


def _run_lidar_ldlidar(
    dcfg: Any, seconds: float, out: Out, _robot: Any, _calib: Any, viewer_port: int | None = None
) -> int:
    from drivers.ldlidar.probe import probe_lidar

    return _with_scan_viewer(probe_lidar, dcfg, seconds, out, viewer_port)


def _run_camera(
    dcfg: Any, seconds: float, out: Out, robot: Any, calib: Any, viewer_port: int | None = None
) -> int:
    from drivers.camera.probe import probe_camera

    det = dcfg.detector
    d_min = robot.controller.d_col
    limit = camera_bearing_limit(calib, det.ball_radius_m, d_min, det.border_margin_px)
    beta_con = robot.controller.beta_con
    verdict = "OK" if beta_con <= limit else "WARNING: the ball can leave the image"
    out(
        f"camera: controller.beta_con = {beta_con:.3f} rad; a {det.ball_radius_m:g} m ball at "
        f"d_col = {d_min:g} m stays in view up to {limit:.3f} rad: {verdict}"
    )
    if viewer_port is None:
        return probe_camera(dcfg, seconds, out, calibration=calib)
    show = CameraViewer(viewer_port, dcfg.detector)
    try:
        return probe_camera(dcfg, seconds, out, calibration=calib, frame_hook=show)
    finally:
        show.close()


class _Viewer:
    def __init__(self, port: int) -> None:
        from drivers.extras import require

        self.rr = require("rerun", "--viewer")
        self.rec = self.rr.RecordingStream("platoon-probe", make_default=False)
        self.rec.spawn(port=port, connect=True)

    def close(self) -> None:
        self.rec.flush(timeout_sec=5.0)
        self.rec.disconnect()


class ScanViewer(_Viewer):
    """``platoon-probe lidar --viewer``: every scan's points (body frame, x forward)
    and the sensor's origin in a Rerun viewer."""

    def __call__(self, scan: Any) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("wall_time", timestamp=time.time())
        rec.log("lidar/origin", rr.Points2D([[0.0, 0.0]], radii=[0.05], colors=[(230, 0, 0)]))
        rec.log("lidar/scan", rr.Points2D(np.asarray(scan.points, dtype=np.float32), radii=[0.02]))


class CameraViewer(_Viewer):
    """``platoon-probe camera --viewer``: each frame (at most ``rate_hz``) to a Rerun
    viewer: the image with the ball's outline and range, the HSV mask the detector
    thresholds, and the range as a time series, so the colour thresholds can be tuned
    by looking. A viewer is spawned on 127.0.0.1:PORT if none listens."""

    def __init__(self, port: int, detector_cfg: Any, rate_hz: float = 5.0) -> None:
        super().__init__(port)
        self.cfg = detector_cfg
        self.every = 1.0 / rate_hz
        self.last = -math.inf

    def __call__(self, stamp: float, frame: Any, obs: Any) -> None:
        if stamp - self.last < self.every:
            return
        self.last = stamp
        from drivers.camera.detector import colour_mask

        rr, rec = self.rr, self.rec
        rec.set_time("wall_time", timestamp=time.time())
        rec.log("camera/image", rr.Image(frame, color_model="BGR"))
        rec.log("camera/mask", rr.Image(colour_mask(frame, self.cfg)))
        if obs is None:
            rec.log("camera/image/ball", rr.Clear(recursive=False))
            return
        ok = obs.accepted
        label = (
            f"{obs.range_m:.2f} m, {math.degrees(obs.bearing_rad):+.1f} deg"
            if ok
            else (f"rejected: {obs.rejection}")
        )
        rec.log(
            "camera/image/ball",
            rr.Ellipses2D(
                centers=[[obs.u_px, obs.v_px]],
                half_sizes=[[obs.radius_px, obs.radius_px]],
                colors=[(0, 220, 0) if ok else (230, 0, 0)],
                labels=[label],
            ),
        )
        if ok:
            rec.log("camera/range_m", rr.Scalars(obs.range_m))


RUNNERS: dict[str, Callable[..., int]] = {  # (dcfg, seconds, out, robot, calib[, viewer_port])
    "motor": _run_motor,
    "motor_odrive": _run_motor_odrive,
    "lidar": _run_lidar,
    "lidar_ldlidar": _run_lidar_ldlidar,
    "camera": _run_camera,
}
"""bench-check name (the values of :data:`PROBES`) -> runner."""


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog="platoon-probe",
        description="Bench-check one device of a robot with the driver and config the agent uses "
        "(never commands motion).",
        epilog="Examples:\n  platoon-probe motor --config configs/amigobot.yaml\n"
        "  platoon-probe lidar --config configs/amigobot.yaml "
        "--set drivers.lidar.port=/dev/ttyUSB1\n"
        "  platoon-probe camera --config configs/amigobot.yaml --seconds 5\n"
        "Exit status: 0 device OK, 1 device check failed, 2 bad configuration.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("device", choices=DEVICES, help="which device of the robot to check")
    add_config_args(
        ap, set_help="override a config field, e.g. drivers.motor.port=/dev/ttyUSB0 (repeatable)"
    )
    ap.add_argument("--seconds", type=float, default=3.0, help="how long to watch the device")
    ap.add_argument(
        "--viewer",
        nargs="?",
        const=9876,
        default=None,
        type=int,
        metavar="PORT",
        help="show what the device sees in a Rerun viewer on 127.0.0.1:PORT (default 9876; "
        "spawned if none listens): camera: each frame, the ball's outline and range and the "
        "HSV mask, to tune the colour thresholds by looking; lidar: each scan; needs the "
        "'rerun' extra",
    )
    return ap


def _device_config(cfg: Any, device: str) -> Any:
    """The device's driver config dataclass, exactly as the agent builds it."""
    from agent.core.sections import load_driver_config

    section = cfg.drivers.get(device)
    if section is None:
        raise ConfigError(f"drivers.{device}", None, "missing: this robot has no such device")
    kind = section.get("type")
    if (device, kind) not in PROBES:
        have = ", ".join(t for s, t in PROBES if s == device)
        raise ConfigError(
            f"drivers.{device}.type",
            kind,
            f"no bench check for this type (there is one for: {have})",
        )
    return load_driver_config(device, section, f"drivers.{device}")


def _probe(args: argparse.Namespace, cfg: Any, dcfg: Any, calib: Any, out: Out) -> int:
    """Run the device's bench check (with its viewer when ``--viewer``)."""
    kind = str(cfg.drivers[args.device].get("type"))
    runner = RUNNERS[PROBES[(args.device, kind)]]
    if args.viewer is not None:
        return runner(dcfg, args.seconds, out, cfg, calib, viewer_port=args.viewer)
    return runner(dcfg, args.seconds, out, cfg, calib)


def _viewer_problem(args: argparse.Namespace) -> str:
    """Why ``--viewer`` cannot work here ("" if it can): a motor, or no Rerun."""
    if args.viewer is None:
        return ""
    if args.device == "motor":
        return "--viewer: the motor probe has nothing to show"
    from drivers.extras import MissingExtra, require

    try:
        require("rerun", "--viewer")
    except MissingExtra as exc:
        return str(exc)
    return ""


def _missing_extra(device: str, exc: ImportError) -> int:
    """An optional library's ImportError as one line naming the extra (others re-raised)."""
    from drivers.extras import extra_hint

    hint = extra_hint(exc)
    if hint is None:
        raise exc
    print(f"platoon-probe: {device}: {hint}", file=sys.stderr)
    return EXIT_BAD_CONFIG


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from agent.core.config import load_robot_config
    from agent.runtime.preflight import load_calibration

    def fail_config(exc: ConfigError) -> int:
        err = exc if exc.file else exc.in_file(args.config)
        print(f"platoon-probe: {err.one_line()}", file=sys.stderr)
        return EXIT_BAD_CONFIG

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        return fail_config(ConfigError("--seconds", args.seconds, "must be a positive number"))
    problem = _viewer_problem(args)
    if problem:
        print(f"platoon-probe: {problem}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    try:
        cfg = load_robot_config(args.config, args.overrides)
        dcfg = _device_config(cfg, args.device)
        calib = load_calibration(dcfg) if args.device == "camera" else None
    except ConfigError as exc:
        return fail_config(exc)
    except ImportError as exc:  # the camera's calibration reader is OpenCV's
        return _missing_extra(args.device, exc)

    lines: list[str] = []

    def out(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    try:
        rc = _probe(args, cfg, dcfg, calib, out)
    except ImportError as exc:  # an optional library (opencv, can, rerun) not installed
        return _missing_extra(args.device, exc)
    except Exception as exc:  # a driver bug must still end in one line, not a traceback
        print(f"platoon-probe: {args.device}: FAIL: {exc!r}", file=sys.stderr)
        return EXIT_DEVICE_FAILED
    if rc != 0:
        reason = lines[-1] if lines else "no output"
        print(f"platoon-probe: {args.device}: FAIL (check code {rc}): {reason}", file=sys.stderr)
        return EXIT_DEVICE_FAILED
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
