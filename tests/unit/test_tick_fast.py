"""The fast decide() (agent/runtime/tick.py: the written-out scalar law and
the one-robot perception) against the one it replaced, kept verbatim in
tests/reference/decide_v1.py: every field of every record, the state chain
included, the same bits, over random tick sequences."""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control.perception import (
    compensate_motion,
    compensate_motion_xy,
    obstacle_distances,
    obstacle_distances_xy,
)
from agent.core.config import load_robot_config
from agent.runtime.tick import FollowerQ, Policy, TickInputs, TickState, decide
from drivers.base import Detection, Odometry, Scan
from sim_bridge.paths import SCENARIOS
from tests.reference.decide_v1 import decide as decide_v1

# inf and NaN points make numpy warn (inf * 0) in both implementations alike
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

CONFIGS = SCENARIOS.parent
_POLICIES: dict[str, Policy] = {}


def _policy(kind: str) -> Policy:
    if kind not in _POLICIES:
        over = {
            "follower": [],
            "no_rear": ["controller.follower_mask=none"],
            "printed": ["controller.q_reading=printed", "controller.start_envelope=printed"],
        }[kind]
        _POLICIES[kind] = Policy.from_config(
            load_robot_config(CONFIGS / "study_a.yaml", ["loop.rate_hz=100", *over])
        )
    return _POLICIES[kind]


def _bits(v: Any) -> Any:
    """Every float as its bits, recursively (dicts, tuples, dataclasses)."""
    if isinstance(v, float):
        return struct.pack("<d", v)
    if isinstance(v, dict):
        return {k: _bits(x) for k, x in v.items()}
    if isinstance(v, tuple | list):
        return tuple(_bits(x) for x in v)
    if hasattr(v, "__dataclass_fields__"):
        return (type(v).__name__, _bits(tuple(getattr(v, f) for f in v.__dataclass_fields__)))
    if isinstance(v, np.generic):
        return _bits(v.item())
    return v


coord = st.floats(-4.0, 4.0, allow_nan=False)
point = st.tuples(
    st.one_of(coord, st.sampled_from([math.nan, math.inf, 0.0, -0.0])),
    st.one_of(coord, st.sampled_from([math.nan, 0.0, -0.0])),
)


@st.composite
def sequences(draw: Any) -> tuple[str, list[dict[str, Any]]]:
    kind = draw(st.sampled_from(["follower", "no_rear", "printed"]))
    steps = []
    scan_pts = None
    for k in range(draw(st.integers(1, 6))):
        if scan_pts is None or draw(st.booleans()):
            pts = np.array(draw(st.lists(point, min_size=0, max_size=30)), dtype=float)
            scan_pts = pts.reshape(-1, 2)
            if draw(st.booleans()):
                scan_pts.flags.writeable = False  # as a replay's decoder hands it over
        steps.append(
            {
                "det": draw(st.one_of(st.none(), st.tuples(coord, coord))),
                "det_age": draw(st.sampled_from([0.0, 0.02, 5.0])),
                "odom": draw(st.one_of(st.none(), st.tuples(coord, coord, coord))),
                "q": draw(st.one_of(st.none(), st.floats(-0.5, 1.5))),
                "q_age": draw(st.sampled_from([0.01, 9.0])),
                "scan": scan_pts,
                "scan_age": draw(st.sampled_from([0.0, 0.05, 0.3])),
                "estop": draw(st.booleans()) and draw(st.booleans()),
                "k": k,
                "reuse": draw(st.booleans()),
            }
        )
    return kind, steps


def _inputs(s: dict[str, Any], state: TickState) -> TickInputs:
    now = 1.0 + 0.01 * s["k"]
    o = s["odom"]
    return TickInputs(
        now=now,
        state=state,
        motor_connected=True,
        odometry=None if o is None else Odometry(now, o[0], o[1], o[2], 0.2, 0.0),
        estop=s["estop"],
        q=None if s["q"] is None else FollowerQ(s["q"], False, s["q_age"]),
        q_due=s["k"] > 0,
        detection=None if s["det"] is None else Detection(now - s["det_age"], *s["det"]),
        scan=Scan(now - s["scan_age"], s["scan"]),
    )


@settings(max_examples=150, deadline=None)
@given(sequences())
def test_the_fast_decide_is_the_one_it_replaced_bit_for_bit(seq) -> None:
    kind, steps = seq
    policy = _policy(kind)
    if steps[0]["reuse"]:  # as a replay runs it
        policy = replace(policy, reuse_scans=True)
    fast = ref = TickState.initial(policy)
    for s in steps:
        a = decide(policy, _inputs(s, fast))
        b = decide_v1(policy, _inputs(s, ref))
        assert _bits(a) == _bits(b), s
        fast, ref = a.state, b.state


@settings(max_examples=150, deadline=None)
@given(
    st.lists(point, min_size=0, max_size=40),
    st.tuples(coord, coord, coord),
    st.tuples(coord, coord, coord),
    st.tuples(coord, coord),
    st.sampled_from([0.0, 0.7, 1.2]),
    st.booleans(),
)
def test_the_one_robot_perception_is_the_vectorised_one_bit_for_bit(
    pts, then, cur, pred, rear, frozen
) -> None:
    p = np.array(pts, dtype=float).reshape(-1, 2)
    p.flags.writeable = not frozen
    for _ in range(2):  # the second call may come from the world-frame cache
        ref_pts = compensate_motion(p, np.array(then), np.array(cur))
        xy = compensate_motion_xy(p, then, cur, reuse=frozen)
        assert xy.T.tobytes() == np.ascontiguousarray(ref_pts).tobytes()
        ref = obstacle_distances(ref_pts, np.array(pred), 0.3, rear) if len(p) else (math.inf,) * 4
        got = obstacle_distances_xy(xy, pred[0], pred[1], 0.3, rear)
        assert _bits(tuple(float(v) for v in ref)) == _bits(got)
