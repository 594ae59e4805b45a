"""The autouse leak check in tests/conftest.py catches what it claims to catch.

Each case runs a one-test suite in a separate pytest process with the real
conftest, and reads that run's verdict: a test that leaves a Zenoh session, a
grandchild process or a pty open must be reported as an error naming it, and
a clean test must pass.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = (Path(__file__).resolve().parents[1] / "conftest.py").read_text()

CASES = {
    "session": (
        """
        import zenoh
        def test_x():
            c = zenoh.Config()
            c.insert_json5("scouting/multicast/enabled", "false")
            c.insert_json5("listen/endpoints", "[]")
            zenoh.open(c)
        """,
        "Zenoh session(s) left open",
    ),
    "grandchild": (
        """
        import subprocess, sys
        def test_x():
            # The child starts a grandchild in its own session and exits at once:
            # the grandchild is re-parented to init, and still counts.
            subprocess.run([sys.executable, "-c",
                "import subprocess, sys; subprocess.Popen([sys.executable, '-c', "
                "'import time; time.sleep(60)'], start_new_session=True)"], check=True)
        """,
        "left running",
    ),
    "pty": (
        """
        import os
        def test_x():
            os.openpty()
        """,
        "pty file descriptors left open",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_leak_is_reported_with_what_was_left(pytester: pytest.Pytester, case: str) -> None:
    body, message = CASES[case]
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(test_leaky=textwrap.dedent(body))
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-p", "no:xdist")
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines([f"*leak check*{message}*"])


def test_a_clean_test_passes(pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(
        test_clean=textwrap.dedent(
            """
            import os, subprocess, sys
            def test_x():
                subprocess.run([sys.executable, "-c", "pass"], check=True)
                a, b = os.openpty()
                os.close(a)
                os.close(b)
            """
        )
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-p", "no:xdist")
    result.assert_outcomes(passed=1)
