"""Every Zenoh key expression of the robot-to-robot link, in one place.

Why one module: a typo in a key is a silent failure in pub/sub (nobody
subscribes, nothing errors), so keys are built only here, from validated ids.

Layout (prefix ``platoon`` by default, one fleet per prefix):

- ``platoon/<fleet>/<robot>/q``         q sent BY <robot> to its predecessor
  (the predecessor subscribes to its follower's q key; a sender publishes on
  its own key, so a key names exactly one writer);
- ``platoon/<fleet>/<robot>/alive``     <robot>'s liveliness token;
- ``platoon/<fleet>/<robot>/status``    <robot>'s status telemetry;
- ``platoon/<fleet>/<robot>/teleop``    velocity commands for a tele-operated leader;
- ``platoon/<fleet>/<robot>/pose_ext``  external localisation pose for <robot>;
- ``platoon/<fleet>/<robot>/detach``    an operator drops <robot>'s dead follower
  (<robot> then runs as the last robot until that follower is alive again);
- ``platoon/<fleet>/<robot>/odom``      <robot>'s odometry, for observers
  (``platoon-ros2``; ``link.odom_hz``, agent/link/robot_data.py);
- ``platoon/<fleet>/<robot>/scan``      <robot>'s newest range scan, raw rays
  when its driver has them (``link.scan_hz``);
- ``platoon/<fleet>/estop``             the fleet-wide emergency stop (published
  by operators; every robot also answers queries on it with its latched state).

The sim bridge's sensor topics (``sim/<fleet>/<robot>/...``) are a device
protocol and live in :mod:`drivers.sim.wire`.
"""

from __future__ import annotations

from drivers.ids import ID_CHARS, ID_RULE, MAX_ID_LEN, id_problem, validate_id

__all__ = [
    "DEFAULT_PREFIX",
    "ID_CHARS",
    "ID_RULE",
    "MAX_ID_LEN",
    "FleetKeys",
    "id_problem",
    "validate_id",
    "validate_prefix",
]

DEFAULT_PREFIX = "platoon"


def validate_prefix(prefix: str) -> str:
    """A prefix may span several chunks (``lab/platoon``); each must be a valid id."""
    if not isinstance(prefix, str) or not prefix:
        raise ValueError("prefix: must be a non-empty string")
    for chunk in prefix.split("/"):
        validate_id(chunk, "prefix")
    return prefix


class FleetKeys:
    """Key expressions of one fleet. Ids are validated on construction / use."""

    def __init__(self, fleet: str, prefix: str = DEFAULT_PREFIX) -> None:
        self.prefix = validate_prefix(prefix)
        self.fleet = validate_id(fleet, "fleet")
        self.root = f"{self.prefix}/{self.fleet}"

    def _robot(self, robot: str, leaf: str) -> str:
        return f"{self.root}/{validate_id(robot, 'robot')}/{leaf}"

    def q(self, robot: str) -> str:
        """Where ``robot`` publishes the q it sends to its predecessor."""
        return self._robot(robot, "q")

    def alive(self, robot: str) -> str:
        return self._robot(robot, "alive")

    def status(self, robot: str) -> str:
        return self._robot(robot, "status")

    def teleop(self, robot: str) -> str:
        return self._robot(robot, "teleop")

    def pose_ext(self, robot: str) -> str:
        return self._robot(robot, "pose_ext")

    def detach(self, robot: str) -> str:
        """Where an operator tells ``robot`` that its follower has left the fleet."""
        return self._robot(robot, "detach")

    def odom(self, robot: str) -> str:
        """Where ``robot`` shares its odometry with observers (never read by the law)."""
        return self._robot(robot, "odom")

    def scan(self, robot: str) -> str:
        """Where ``robot`` shares its newest range scan with observers."""
        return self._robot(robot, "scan")

    def estop(self) -> str:
        return f"{self.root}/estop"

    def all_alive(self) -> str:
        """Every robot's token, for fleet monitors (``platoon/<fleet>/*/alive``)."""
        return f"{self.root}/*/alive"

    def all_status(self) -> str:
        return f"{self.root}/*/status"
