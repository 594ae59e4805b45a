"""decide() is pure: the same TickInputs give the same TickRecord, bit for bit,
and a recorded run replays exactly; the guard and the fail-safe rules hold."""

from __future__ import annotations

import math
import pickle
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control.apc import SCALAR, ApcInput, apc_step
from agent.control.guard import Guard
from agent.core.config import RobotConfig, load_robot_config
from agent.core.schema import to_dict
from agent.runtime.tick import (
    ODOM_HISTORY,
    FollowerQ,
    Policy,
    Teleop,
    TickInputs,
    TickRecord,
    TickState,
    decide,
)
from drivers.base import Detection, Odometry, Pose2D, Scan
from sim_bridge.paths import SCENARIOS

CONFIGS = SCENARIOS.parent


def _cfg(role: str = "follower", pose_source: str = "sim") -> RobotConfig:
    base = load_robot_config(CONFIGS / "amigobot.yaml")
    data = to_dict(base)
    data["robot"]["follower"] = "amigo3"
    if role == "leader":
        data["robot"].update(role="leader", predecessor=None)
        data["leader"] = {"pose_source": pose_source, "waypoints": [[5.0, 0.0]]}
        data["drivers"] = {"motor": {"type": "sim"}, "pose": {"type": "sim"}}
    from agent.core.config import robot_config_from_dict

    return robot_config_from_dict(data)


@pytest.fixture(scope="module")
def follower() -> Policy:
    return Policy.from_config(_cfg())


def _scan(now: float, n: int = 90) -> Scan:
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    r = 1.5 + 0.3 * np.cos(3 * a)
    return Scan(stamp=now, points=np.c_[r * np.cos(a), r * np.sin(a)])


def _inputs(
    p: Policy, now: float = 1.0, state: TickState | None = None, **kw: object
) -> TickInputs:
    """A healthy follower tick: predecessor ahead, fresh scan, q from the follower."""
    fields: dict[str, object] = dict(
        now=now,
        state=state or TickState.initial(p),
        motor_connected=True,
        odometry=Odometry(now, 0.1 * now, 0.0, 0.01, 0.1, 0.0),
        estop=False,
        q=FollowerQ(q=0.8, halt=False, age=0.02),
        follower_alive=True,
        detection=Detection(now, 0.9, 0.05),
        scan=_scan(now),
    )
    fields.update(kw)
    return TickInputs(**fields)  # type: ignore[arg-type]


def _bits(obj: object) -> bytes:
    """Bitwise identity of a record (floats, NaN payloads, arrays' bytes, order)."""
    return pickle.dumps(obj, protocol=5)


def test_same_inputs_same_record_and_inputs_untouched(follower: Policy) -> None:
    x = _inputs(follower)
    before = _bits(x)
    a, b = decide(follower, x), decide(follower, x)
    assert _bits(a) == _bits(b)
    assert _bits(x) == before  # decide does not mutate its inputs
    assert a.q_out is not None and 0.0 <= a.q_out <= 1.0 and not a.halt


def test_a_recorded_run_replays_bit_for_bit(follower: Policy) -> None:
    """What the later record/replay issue will do: chain the states, keep every
    (inputs, record), then decide each recorded input again."""
    rng = np.random.default_rng(3)
    state = TickState.initial(follower)
    log: list[tuple[TickInputs, TickRecord]] = []
    for k in range(200):
        now = 0.02 * k
        det = (
            None if 80 <= k < 90 else Detection(now, 0.95 + 0.1 * rng.random(), 0.02 * rng.normal())
        )
        x = _inputs(follower, now, state, detection=det, scan=_scan(now - 0.05 * (k % 3)))
        r = decide(follower, x)
        log.append((x, r))
        state = r.state
    for x, r in log:
        assert _bits(decide(follower, x)) == _bits(r)
    assert [e.text for _, r in log for e in r.events if "predecessor" in e.text] == [
        "lost predecessor: stop translating, q = 0 to the predecessor",
        "predecessor seen again",
    ]


def test_decide_is_the_scalar_law_then_the_guard(follower: Policy) -> None:
    x = _inputs(follower, scan=Scan(1.0, np.zeros((0, 2))))  # no obstacles
    r = decide(follower, x)
    d, beta = math.hypot(0.9, 0.05), math.atan2(0.05, 0.9)
    inp = ApcInput(d, beta, math.inf, math.inf, math.inf, math.inf, 0.8)  # type: ignore[arg-type]
    out = apc_step(follower.apc, TickState.initial(follower).apc, inp, follower.dt, SCALAR)
    u, w = Guard(follower.u_max, follower.w_max).filter(float(out.u), float(out.w))
    assert (r.u, r.w) == (u, w)
    assert r.q_out == float(out.q_out)
    assert r.state.apc == out.state


@pytest.mark.parametrize(
    ("change", "zeroed"),
    [
        ({"scan": None}, ("stale:scan",)),
        ({"scan": Scan(0.0, np.zeros((0, 2)))}, ("stale:scan",)),  # 1 s old
        ({"motor_connected": False}, ("stale:motor",)),
        ({"estop": True}, ("estop",)),
    ],
)
def test_stale_input_or_estop_means_zero_and_halt(
    follower: Policy, change: dict[str, object], zeroed: tuple[str, ...]
) -> None:
    r = decide(follower, replace(_inputs(follower), **change))  # type: ignore[arg-type]
    assert (r.u, r.w) == (0.0, 0.0) and r.zeroed == zeroed
    if "estop" not in change:
        assert r.halt and r.q_out == 0.0


def test_lost_predecessor_stops_and_sends_halt(follower: Policy) -> None:
    r = decide(follower, _inputs(follower, detection=None))
    assert (r.u, r.w) == (0.0, 0.0) and r.halt and r.q_out == 0.0 and r.state.lost
    assert r.events[0].text.startswith("lost predecessor")
    again = decide(follower, _inputs(follower, 1.02, r.state))
    assert not again.state.lost and again.events[0].text == "predecessor seen again"
    old = Detection(0.0, 0.9, 0.05)  # older than safety.detection_timeout
    assert decide(follower, _inputs(follower, detection=old)).halt


def test_q_from_the_follower(follower: Policy) -> None:
    t_q = follower.q_timeout
    stale = decide(follower, _inputs(follower, q=FollowerQ(0.8, False, t_q + 0.01)))
    assert stale.diag["q_in"] == 0.0 and stale.halt and stale.q_out == 0.0
    edge = decide(follower, _inputs(follower, q=FollowerQ(0.8, False, t_q)))
    assert edge.diag["q_in"] == 0.8 and not edge.halt  # exactly q_timeout old: fresh
    first = decide(follower, _inputs(follower, q=None, q_due=False))
    assert first.diag["q_in"] == 0.0 and not first.halt  # first lockstep step
    assert decide(follower, _inputs(follower, q=None)).halt
    forwarded = decide(follower, _inputs(follower, q=FollowerQ(0.0, True, 0.0)))
    assert forwarded.halt and forwarded.q_out == 0.0
    last = decide(follower, _inputs(follower, q=None, q_waived=True))
    assert last.diag["q_in"] == 1.0 and not last.halt


def test_follower_liveliness_changes_are_events(follower: Policy) -> None:
    r = decide(follower, _inputs(follower, follower_alive=False))
    assert [e.text for e in r.events] == ["follower liveliness lost"]
    r2 = decide(follower, _inputs(follower, 1.02, r.state, follower_alive=False))
    assert r2.events == ()
    r3 = decide(follower, _inputs(follower, 1.04, r2.state, follower_alive=True))
    assert [(e.text, e.level) for e in r3.events] == [("follower liveliness back", "INFO")]


def test_odometry_history_is_bounded(follower: Policy) -> None:
    state = TickState.initial(follower)
    for k in range(ODOM_HISTORY + 10):
        state = decide(follower, _inputs(follower, 0.02 * k, state)).state
    assert len(state.odom) == ODOM_HISTORY and state.odom[-1][0] == 0.02 * (ODOM_HISTORY + 9)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-3, 3),
    y=st.floats(-3, 3),
    q=st.floats(0, 1),
    age=st.floats(0, 2),
    estop=st.booleans(),
)
def test_command_is_always_inside_the_diamond(
    follower: Policy, x: float, y: float, q: float, age: float, estop: bool
) -> None:
    r = decide(
        follower,
        _inputs(follower, detection=Detection(1.0, x, y), q=FollowerQ(q, False, age), estop=estop),
    )
    assert math.isfinite(r.u) and math.isfinite(r.w)
    assert abs(r.u) / follower.u_max + abs(r.w) / follower.w_max <= 1.0 + 1e-12
    assert r.q_out is not None and 0.0 <= r.q_out <= 1.0
    if estop:
        assert (r.u, r.w) == (0.0, 0.0)


def test_leader_follows_its_pose_and_stops_on_a_stale_one() -> None:
    p = Policy.from_config(_cfg("leader"))
    base = TickInputs(
        now=1.0,
        state=TickState.initial(p),
        motor_connected=True,
        odometry=None,
        estop=False,
        q=FollowerQ(1.0, False, 0.0),
        pose=Pose2D(1.0, 0.0, 0.0, 0.0),
    )
    r = decide(p, base)
    assert r.u > 0 and r.q_out is None and r.zeroed == ()
    stale = decide(p, replace(base, pose=Pose2D(0.0, 0.0, 0.0, 0.0)))
    assert (stale.u, stale.w) == (0.0, 0.0) and stale.stale == ("pose",)
    slowed = decide(p, replace(base, q=FollowerQ(0.0, False, 0.0)))
    assert slowed.u == 0.0  # q_in = 0: the leader waits for its follower
    near = decide(p, replace(base, pose=Pose2D(1.0, 5.0, 0.0, 0.0)))
    assert near.state.leader.done and near.events[0].text == "goal reached"


def test_teleop_leader_is_scaled_by_q_and_ages_out() -> None:
    p = Policy.from_config(_cfg("leader", "teleop"))
    base = TickInputs(
        now=1.0,
        state=TickState.initial(p),
        motor_connected=True,
        odometry=None,
        estop=False,
        q=FollowerQ(0.5, False, 0.0),
        teleop=Teleop(0.99, 0.2, 0.1),
    )
    r = decide(p, base)
    assert (r.u, r.w) == Guard(p.u_max, p.w_max).filter(0.5 * 0.2, 0.1)
    old = decide(p, replace(base, teleop=Teleop(0.0, 0.2, 0.1)))
    assert (old.u, old.w) == (0.0, 0.0)
    assert decide(p, replace(base, teleop=None)).u == 0.0
