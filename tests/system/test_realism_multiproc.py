"""The ``realistic`` profile in the multi-process backend: deterministic per seed
(issue 17). One behaviour, the cheapest run that shows it: the short course, 3 s."""

from __future__ import annotations

import json
from pathlib import Path

from tests.sim_procs import platoon_sim


def test_the_realistic_profile_is_deterministic_per_seed_multiprocess(tmp_path: Path) -> None:
    """One short multi-process run per seed repeat: the final poses agree to the bit."""
    finals = []
    for n in range(2):
        out = tmp_path / f"r{n}"
        args = ("--realism", "realistic", "--duration", "3", "--no-record", "--quiet")
        res = platoon_sim(out, *args)
        assert res.returncode in (0, 1), res.stderr[-2000:]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["realism"]["tau"] > 0
        finals.append(summary["final_poses"])
        # every lockstep q wait found its q: the followers' clocks run ahead of
        # one another by realism.clock's offsets (up to two steps), and a wait
        # for the wrong stamp timed out and then took whichever q the race left
        assert {a["q_waits_missed"] for a in summary["agents"].values()} == {0}, summary["agents"]
        # the followers hold each 30 fps frame's detection until the next one, so
        # the platoon drives off (a detection aged out after half a step kept
        # every follower "lost", q = 0, and the leader at its start)
        assert summary["final_poses"][0][0] - summary["start_poses"]["leader"][0] > 0.1
    assert finals[0] == finals[1]
