"""Profile one lockstep multi-process run: the bridge and one follower under cProfile.

Why a separate script: ``platoon-sim`` starts its processes with fixed
commands, so to see where the bridge's and an agent's Python time goes we
start the same processes ourselves, the same way (the configs come from
:func:`sim_bridge.backends.multiproc.agent_configs`, no telemetry), with
``python -m cProfile -o`` in front of the bridge and of one follower. The other
agents run as usual. The profiler slows the two profiled processes, so read the
shares, not the times. Every process is ours, started with :mod:`subprocess`
(no fork after ``zenoh.open``) and ended by its own PID.

Run: ``.venv/bin/python benchmarks/profile_lockstep.py [scenario] [--duration S]
[--follower ID] [--top N]``; prints the top functions by cumulative and by own
time for both profiles.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import pstats
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sim_bridge.backends.multiproc import agent_configs, free_port  # noqa: E402
from sim_bridge.scenario import load_scenario  # noqa: E402

PY = sys.executable


def _stop(p: subprocess.Popen, grace: float = 10.0) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _top(path: Path, sort: str, n: int) -> str:
    buf = io.StringIO()
    st = pstats.Stats(str(path), stream=buf)
    st.strip_dirs().sort_stats(sort).print_stats(n)
    return buf.getvalue()


def profile(scenario: Path, duration: float, follower: str | None, top: int) -> dict[str, Path]:
    ls = load_scenario(scenario)
    ls.scenario.duration = duration
    tmp = Path(tempfile.mkdtemp(prefix="platoon-prof-"))
    ep = f"tcp/127.0.0.1:{free_port()}"
    paths = agent_configs(ls, tmp, ep, None, str(uuid.uuid4()), None, 5.0)
    fid = follower or ls.ids[1]
    profs = {"bridge": tmp / "bridge.prof", fid: tmp / f"{fid}.prof"}
    bridge = subprocess.Popen(
        [
            *(
                PY,
                "-m",
                "cProfile",
                "-o",
                str(profs["bridge"]),
                "-m",
                "sim_bridge.backends.bridge_cli",
            ),
            *("--scenario", str(ls.path), "--listen", ep, "--duration", str(duration)),
            *("--quiet", "--summary", str(tmp / "bridge_summary.json")),
        ],
        cwd=ROOT,
    )
    agents = []
    try:
        for rid, cfg in zip(ls.ids, paths, strict=True):
            pre = ["-m", "cProfile", "-o", str(profs[rid])] if rid == fid else []
            agents.append(
                subprocess.Popen(
                    [
                        *(PY, *pre, "-m", "agent.runtime.cli", "--config", str(cfg)),
                        *("--stats-out", str(tmp / f"{rid}.stats.json")),
                    ],
                    cwd=ROOT,
                    stdout=subprocess.DEVNULL,
                )
            )
        t0 = time.monotonic()
        bridge.wait(timeout=600)
        print(f"bridge done after {time.monotonic() - t0:.1f} s; output in {tmp}")
    finally:
        for p in agents:
            _stop(p)
        _stop(bridge)
    for name, path in profs.items():
        with contextlib.suppress(OSError):
            print(f"==== {name}: by cumulative time")
            print(_top(path, "cumulative", top))
            print(f"==== {name}: by own time")
            print(_top(path, "tottime", top))
    return profs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "scenario", nargs="?", type=Path, default=ROOT / "configs/scenarios/study_a.yaml"
    )
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--follower", default=None, help="which follower to profile (default: first)")
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args(argv)
    profile(a.scenario, a.duration, a.follower, a.top)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
