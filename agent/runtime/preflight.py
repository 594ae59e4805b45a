"""What ``platoon-agent --check`` verifies beyond the schema: the files the run needs.

A config can be well-formed and still fail at start: the camera's calibration file
is missing or is for another resolution, a certificate is not a PEM file (or not
readable: ``os.access`` says yes to root for any file, so the file is read), or
the telemetry recording cannot be written. Each of these is a
:class:`~agent.core.schema.ConfigError` naming the field, found before anything
opens, so ``--check`` saying OK means the run gets past its start.

Nothing here opens a device or a session; the only thing written is a
temporary file, removed at once, in the telemetry path's nearest existing
directory (the agent creates the missing ones at start).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from agent.core.schema import ConfigError
from drivers.base import DriverConfigError

_PEM = {
    "root_ca": b"-----BEGIN CERTIFICATE-----",
    "certificate": b"-----BEGIN CERTIFICATE-----",
    "private_key": b"PRIVATE KEY-----",
}


def load_calibration(dcfg: Any, field: str = "drivers.camera.calibration_file") -> Any:
    """The ball camera's calibration, or a ConfigError naming ``field``."""
    from drivers.camera.detector import CameraCalibration
    from drivers.camera.driver import resolve_calibration_path

    path = resolve_calibration_path(dcfg.calibration_file)
    try:
        calib = CameraCalibration.load(path)
    except DriverConfigError as exc:
        raise ConfigError(field, dcfg.calibration_file, exc.reason) from None
    except (ValueError, OSError, KeyError, TypeError) as exc:
        reason = str(exc).partition(": ")[2] or str(exc) or type(exc).__name__
        raise ConfigError(field, dcfg.calibration_file, " ".join(reason.split())) from None
    except Exception as exc:  # a YAML or OpenCV error of a corrupt file: still one line
        raise ConfigError(field, dcfg.calibration_file, f"cannot load: {exc!r}"[:200]) from None
    if (calib.width, calib.height) != (dcfg.width, dcfg.height):
        raise ConfigError(
            field,
            dcfg.calibration_file,
            f"is for {calib.width}x{calib.height} but the camera runs at "
            f"{dcfg.width}x{dcfg.height} (calibrate at the capture resolution)",
        )
    return calib


def _check_pem(field: str, path: str, marker: bytes) -> None:
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as exc:
        raise ConfigError(field, path, f"cannot read: {exc.strerror}") from None
    if marker not in head:
        raise ConfigError(field, path, f"not a PEM file (no {marker.decode()!r} line)")


def check_writable(field: str, path: str) -> None:
    """``path`` can be created or appended to by this process (ConfigError if not)."""
    p = Path(path).expanduser()
    if p.is_dir():
        raise ConfigError(field, path, "is a directory, not a file")
    if p.exists():
        try:
            with open(p, "ab"):
                pass
        except OSError as exc:
            raise ConfigError(field, path, f"cannot write: {exc.strerror}") from None
        return
    parent = p.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(field, path, f"{parent} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise ConfigError(field, path, f"cannot write in {parent}: {exc.strerror}") from None


def check_run_files(cfg: Any) -> None:
    """Every file a run of ``cfg`` reads or writes at start; raises ConfigError."""
    from agent.core.sections import build_section, load_driver_config

    cam = cfg.drivers.get("camera")
    if isinstance(cam, dict) and cam.get("type") == "ball":
        load_calibration(load_driver_config("camera", cam, "drivers.camera"))
    if cfg.link:
        sec = build_section(cfg, "link").security
        for name, marker in _PEM.items():
            value = getattr(sec, name, "")
            if value:
                _check_pem(f"link.security.{name}", value, marker)
    if cfg.telemetry:
        tel = build_section(cfg, "telemetry")
        if tel.enabled and tel.path and tel.sink in ("file", "grpc", "serve"):
            check_writable("telemetry.path", tel.path)
    rec = build_section(cfg, "recorder")
    if rec.enabled:
        from agent.replay.ticklog import default_dir

        d = Path(rec.dir).expanduser() if rec.dir else default_dir()
        if d.exists() and not d.is_dir():
            raise ConfigError("recorder.dir", str(d), "is a file, not a directory")
        check_writable("recorder.dir", str(d / "probe.ticks"))
