"""The driver base class and the error hierarchy (drivers/base.py), without devices.

Real drivers on their fake devices are checked for the same contract in the
device test files (start failures raise DriverInitError, ``with`` closes).
"""

from __future__ import annotations

import threading

import pytest

from drivers.base import (
    Detection,
    Driver,
    DriverConfigError,
    DriverError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
    MotorBoard,
    Scan,
    Sensor,
)
from drivers.sim.driver import SimCamera, SimLidar, SimMotorBoard, SimPose


class Toy(Sensor[Scan]):
    """Counts its hooks; ``fail`` is raised by ``_open``."""

    def __init__(self, fail: BaseException | None = None) -> None:
        self.fail = fail
        self.opens = 0
        self.shutdowns = 0

    def _open(self) -> None:
        self.opens += 1
        if self.fail is not None:
            raise self.fail

    def _shutdown(self) -> None:
        self.shutdowns += 1

    def latest(self) -> Scan | None:
        return Scan(0.0) if self.started and not self.closed else None


# ---------------------------------------------------------------- life cycle


def test_start_is_idempotent_and_close_runs_shutdown_once() -> None:
    d = Toy()
    assert not d.started and not d.closed
    d.start()
    d.start()
    assert d.opens == 1 and d.started and d.latest() is not None
    d.close()
    d.close()
    assert d.shutdowns == 1 and d.closed and d.latest() is None


def test_start_after_close_does_nothing() -> None:
    d = Toy()
    d.close()
    d.start()
    assert d.opens == 0 and not d.started and d.shutdowns == 1


def test_close_without_start_still_releases() -> None:
    """A driver may own resources from its constructor; close() always runs the hook."""
    d = Toy()
    d.close()
    assert d.shutdowns == 1


def test_close_from_many_threads_runs_shutdown_once() -> None:
    d = Toy()
    d.start()
    go = threading.Barrier(8)

    def closer() -> None:
        go.wait()
        d.close()

    threads = [threading.Thread(target=closer) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert d.shutdowns == 1


def test_context_manager_starts_and_closes_even_on_error() -> None:
    with Toy() as d:
        assert d.started and not d.closed
    assert d.closed and d.shutdowns == 1
    with pytest.raises(RuntimeError, match="boom"), Toy() as d2:
        raise RuntimeError("boom")
    assert d2.closed and d2.shutdowns == 1


@pytest.mark.parametrize(
    "cause",
    [OSError("no such port"), ValueError("bad reply"), DriverTimeoutError("no answer in 1 s")],
)
def test_a_failed_start_raises_init_error_with_the_cause_and_closes(cause: Exception) -> None:
    d = Toy(fail=cause)
    with pytest.raises(DriverInitError) as info:
        d.start()
    assert str(info.value) == str(cause)  # one line, the device's reason unchanged
    assert info.value.__cause__ is cause
    assert d.closed and d.shutdowns == 1 and not d.started
    d.start()  # a failed driver stays closed: make a new one
    assert d.opens == 1


def test_an_init_error_subclass_passes_through_unwrapped() -> None:
    class HealthError(DriverInitError):
        pass

    err = HealthError("health ERROR")
    d = Toy(fail=err)
    with pytest.raises(HealthError) as info:
        d.start()
    assert info.value is err and d.closed


def test_bugs_and_interrupts_are_not_disguised_as_init_errors() -> None:
    for exc in (KeyboardInterrupt(), AttributeError("typo")):
        d = Toy(fail=exc)
        with pytest.raises(type(exc)):
            d.start()
        assert d.closed and d.shutdowns == 1


def test_failed_start_in_a_with_statement_closes() -> None:
    d = Toy(fail=OSError("gone"))
    with pytest.raises(DriverInitError), d:
        raise AssertionError("not reached")
    assert d.closed and d.shutdowns == 1


# ---------------------------------------------------------------- interfaces


def test_sensor_and_motor_board_are_abstract() -> None:
    class NoLatest(Sensor[Detection]):
        pass

    with pytest.raises(TypeError):
        NoLatest()  # type: ignore[abstract]
    with pytest.raises(TypeError):
        MotorBoard()  # type: ignore[abstract]


def test_sim_drivers_inherit_start_and_close() -> None:
    """The sim views own nothing: no start/close copies of their own."""
    for cls in (SimLidar, SimCamera, SimPose, SimMotorBoard):
        assert issubclass(cls, Driver)
        assert "start" not in vars(cls) and "close" not in vars(cls)
    for cls in (SimLidar, SimCamera, SimPose):
        assert "_open" not in vars(cls) and "_shutdown" not in vars(cls)


# ---------------------------------------------------------------- errors


def test_error_hierarchy() -> None:
    for cls in (DriverInitError, DriverIOError, DriverTimeoutError, DriverConfigError):
        assert issubclass(cls, DriverError)
    assert issubclass(DriverTimeoutError, TimeoutError)
    assert issubclass(DriverConfigError, ValueError)  # generic config checks still catch it
    assert not issubclass(DriverInitError, DriverIOError)
    assert not issubclass(DriverIOError, DriverInitError)


def test_config_error_carries_field_and_reason() -> None:
    err = DriverConfigError("hsv_ranges[1]", "need 6 numbers")
    assert (err.field, err.reason) == ("hsv_ranges[1]", "need 6 numbers")
    assert str(err) == "hsv_ranges[1]: need 6 numbers"
    nested = err.within("detector")
    assert (nested.field, nested.reason) == ("detector.hsv_ranges[1]", "need 6 numbers")
    # a reason that itself contains ": " survives intact (no parsing back)
    tricky = DriverConfigError("prefix", "chunk: printable ASCII only")
    assert (tricky.field, tricky.reason) == ("prefix", "chunk: printable ASCII only")
