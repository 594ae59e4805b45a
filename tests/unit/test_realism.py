"""The ``realism:`` imperfections (issue 17): each model does what docs/realism.md
says, the profile is deterministic per seed, a wrong field is one line, exit 2."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.core.schema import ConfigError
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.backends.stepper import WorldStepper
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import load_scenario
from sim_bridge.world.actuation import Actuation
from sim_bridge.world.kinematics import wrap_angle
from sim_bridge.world.realism import Realism, resolve
from sim_bridge.world.sensors import beam_angles

REPO = Path(__file__).resolve().parents[2]
SHORT = SCENARIOS / "short.yaml"
DT = 0.01


def _actuation(**kw: float) -> Actuation:
    r = Realism(**kw)  # type: ignore[arg-type]
    return Actuation(r, np.array([0.15]), DT, np.random.default_rng(3), np.zeros((1, 3)))


def test_a_lagged_motor_reaches_63_percent_of_a_step_in_its_time_constant() -> None:
    tau, step = 0.2, 0.4
    act = _actuation(tau=tau)
    u = np.array([step])
    reached = []
    for _ in range(round(2 * tau / DT)):
        act.step(u, np.zeros(1))
        reached.append(act.wheels[0, 0] / step)
    n = round(tau / DT)
    assert reached[n - 1] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-9)
    assert all(np.diff(reached) > 0) and reached[-1] < 1.0  # first order: no overshoot


def test_wheel_quantisation_and_acceleration_limit_hold() -> None:
    q, a = 0.02, 0.3
    act = _actuation(wheel_quantum=q, accel_limit=a)
    u, w = np.array([0.337]), np.array([0.41])
    prev = act.wheels.copy()
    for _ in range(300):
        act.step(u, w)
        assert np.all(np.abs(act.wheels - prev) <= a * DT + 1e-12)
        prev = act.wheels.copy()
    # settled on the quantised command, a multiple of the board's unit
    target = np.array([0.337 - 0.15 * 0.41, 0.337 + 0.15 * 0.41])
    assert act.wheels[0] == pytest.approx(np.round(target / q) * q, abs=1e-12)
    assert np.allclose(act.wheels[0] / q, np.round(act.wheels[0] / q), atol=1e-9)


def test_a_slipping_wheels_odometry_drifts_from_ground_truth_by_the_set_share() -> None:
    share = 0.08
    act = _actuation(slip_share=share, slip_noise_std=0.02)
    true = np.zeros((1, 3))
    from sim_bridge.world.kinematics import integrate_unicycle

    for _ in range(1000):
        ug, wg = act.step(np.array([0.3]), np.zeros(1))
        true = integrate_unicycle(true, ug, wg, DT)
    odo = float(np.hypot(*act.odom_poses[0, :2]))
    real = float(np.hypot(*true[0, :2]))
    assert odo == pytest.approx(3.0, rel=1e-9)  # the encoders count the wheels' turns
    assert (odo - real) / odo == pytest.approx(share, abs=0.003)


def _stepper(tmp_path: Path, *sets: str) -> WorldStepper:
    ls = load_scenario(SHORT, ["lidar.range_noise_std=0", *sets])
    return WorldStepper(ls)


def _exact_rel(P: np.ndarray) -> np.ndarray:
    d = P[:-1, :2] - P[1:, :2]
    c, s = np.cos(P[1:, 2]), np.sin(P[1:, 2])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def test_camera_detections_arrive_at_the_set_frame_rate_and_latency(tmp_path: Path) -> None:
    fps, latency = 10.0, 0.05
    st = _stepper(tmp_path, f"realism.camera.fps={fps}", f"realism.camera.latency={latency}")
    every, delay = round(1 / (fps * DT)), round(latency / DT)
    history, changes = [], []
    u = np.array([0.3, 0.2, 0.1])
    last = None
    for k in range(60):
        history.append(_exact_rel(st.poses))
        sen = st.sense()
        if k < delay:  # the frames exposed before the start (all at rest) are held
            assert sen.visible.all()
            assert sen.rel == pytest.approx(history[0], abs=1e-12)
        else:
            exposed = (k - delay) // every * every  # the newest frame delivered by step k
            assert sen.visible.all()
            assert sen.rel == pytest.approx(history[exposed], abs=1e-12)
            if last is not None and not np.array_equal(sen.rel, last):
                changes.append(k)
            last = sen.rel.copy()
        st.advance(u, np.array([0.0, 0.3, -0.3]))
    assert changes and all((k - delay) % every == 0 for k in changes)
    assert np.diff(changes).tolist() == [every] * (len(changes) - 1)


def test_camera_frames_drop_above_the_blur_yaw_rate(tmp_path: Path) -> None:
    st = _stepper(tmp_path, "realism.camera.blur_yaw_rate=0.5")
    seen = []
    for w in (0.2, 0.2, 0.8, 0.8, 0.3, -0.7, 0.0):
        sen = st.sense()  # the yaw rate of the step before this exposure
        seen.append(bool(sen.visible[0]))
        st.advance(np.zeros(3), np.array([0.0, w, 0.0]))
    assert seen == [True, True, True, False, False, True, False]
    assert st.cam_timing.blurred[0] == 3


def test_lidar_points_carry_rotation_timing(tmp_path: Path) -> None:
    st = _stepper(tmp_path, "realism.lidar.rotation_timing=true")
    timing = st.lidar_timing
    n = st.lidar_every
    assert n > 1
    poses = []
    k = 2 * n
    for _ in range(k + 1):  # robots turning in place: each beam from its own heading
        poses.append(st.poses.copy())
        sen = st.sense()
        st.advance(np.zeros(3), np.array([0.5, -0.5, 0.5]))
    assert sen.new_scan
    body = beam_angles(st.ls.scenario.lidar)
    assert timing.beam_times[0] == pytest.approx(-(n - 1) * DT)
    assert timing.beam_times[-1] == 0.0
    for j in range(0, len(body), 7):
        P = poses[k + round(timing.beam_times[j] / DT)]
        discs = np.column_stack([P[:, 0], P[:, 1], st.radii])
        want = st.world.raycast(P[:1, :2], P[:1, 2:3] + body[j], 8.0, discs, np.array([0]))[0, 0]
        pts = sen.scans[0]
        got = pts[np.argmin(np.abs(wrap_angle(np.arctan2(pts[:, 1], pts[:, 0]) - body[j])))]
        if np.isfinite(want):
            assert np.hypot(*got) == pytest.approx(want, abs=1e-9)
    # and not all from the stamp's pose: the robot turned 0.045 rad during the rotation
    P = poses[k]
    stamp = st.world.raycast(P[:1, :2], P[:1, 2:3] + body[None, :], 8.0, None, None)[0]
    full = np.full(len(body), np.inf)

    idx = np.round(
        (np.arctan2(sen.scans[0][:, 1], sen.scans[0][:, 0]) + np.pi) * len(body) / (2 * np.pi)
    )
    full[idx.astype(int) % len(body)] = np.hypot(sen.scans[0][:, 0], sen.scans[0][:, 1])
    both = np.isfinite(full) & np.isfinite(stamp)
    assert both.any() and np.abs(full[both] - stamp[both]).max() > 0.01


def test_the_realistic_profile_takes_the_robot_configs_defaults() -> None:
    amigo = load_scenario(SHORT, ["robot_config=amigobot", "realism.profile=realistic"])
    odrive = load_scenario(SHORT, ["robot_config=diffbot_odrive_s1", "realism=realistic"])
    r, o = amigo.realism, odrive.realism
    assert r.wheel_quantum == 0.001 and r.accel_limit == 0.3 and r.fps == 30.0
    assert o.tau == pytest.approx(1 / (2 * math.pi * 10)) and o.wheel_quantum == 0.0
    assert "protocols.md" in r.source["wheel_quantum"]
    ideal = load_scenario(SCENARIOS / "study_a.yaml")
    assert not ideal.realism.any  # Study A stays ideal
    over = resolve(amigo.scenario.realism, amigo.configs[0])
    assert over == r
    tuned = load_scenario(SHORT, ["realism=realistic", "realism.motor.tau=0.3"])
    assert tuned.realism.tau == 0.3 and tuned.realism.source["tau"] == "scenario"


def _batch_run(seed: int) -> dict[str, np.ndarray]:
    ls = load_scenario(SHORT, ["realism=realistic", f"seed={seed}"])
    sim = BatchSim(ls, trace_every=5)
    for _ in range(150):
        sim.step()
    return sim.trace.arrays()


def test_the_realistic_profile_is_deterministic_per_seed_in_process() -> None:
    a, b, c = _batch_run(7), _batch_run(7), _batch_run(8)
    for key in ("poses", "u", "w", "q_out"):
        assert np.array_equal(a[key], b[key]), key
    assert not np.array_equal(a["poses"], c["poses"])  # the seed draws the noise


@pytest.mark.parametrize(
    ("setting", "field"),
    [
        ("realism.motor.tau=-0.1", "realism.motor.tau"),
        ("realism.slip.share=0.95", "realism.slip.share"),
        ("realism.camera.fpz=30", "realism.camera.fpz"),
        ("realism.profile=gazebo", "realism.profile"),
        ("realism.lidar.rotation_timing=3", "realism.lidar.rotation_timing"),
        ("realism=[1]", "realism"),
    ],
)
def test_a_wrong_realism_field_is_named_in_one_line(setting: str, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_scenario(SHORT, [setting])
    line = exc.value.one_line()
    assert "\n" not in line and f"{field} = " in line


def test_platoon_sim_with_a_wrong_realism_field_exits_2_with_one_line() -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "--scenario",
            str(SHORT),
            "--realism",
            "realistic",
            "--set",
            "realism.camera.latency=-1",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "realism.camera.latency" in lines[0], res.stderr


def test_q_arrives_after_the_link_delay_and_jitter_in_the_receivers_clock() -> None:
    from agent.core.schema import load_dataclass
    from drivers.sim.faults import QFaultFilter, SimFaultsConfig
    from sim_bridge.faults.spec import sim_faults_section

    delay, jitter = 0.1, 0.05
    ls = load_scenario(
        SHORT,
        [
            f"realism.link.delay={delay}",
            f"realism.link.jitter={jitter}",
            "realism.clock.offset_max=0.3",
        ],
    )
    off = WorldStepper(ls).clock_offset
    assert np.all((off >= 0) & (off <= 0.3)) and len(set(off.tolist())) == 3
    sec = sim_faults_section(ls, 0)
    assert sec is not None and sec["clock_skew"] == pytest.approx(off[0] - off[1])
    filt = QFaultFilter(load_dataclass(SimFaultsConfig, sec, "sim_faults"), ls.ids[1])
    lags = []
    for k in range(1, 400):  # the follower stamps with its clock, the leader reads with its own
        sent = (k - 1) * DT + off[1]
        held = filt.receive((sent, k), k * DT + off[0])
        if held is not None:
            lags.append(k - held[1])  # steps between sending and the newest q held
    # one step of the simulator's link plus delay .. delay + jitter, whatever the clocks
    assert min(lags) >= 1 + round(delay / DT) and max(lags) <= 1 + math.ceil((delay + jitter) / DT)
    assert max(lags) - min(lags) >= round(0.5 * jitter / DT)  # the jitter is there
