"""Suite-wide pytest hooks and fixtures: under CI a skipped browser test is a failure, so CI cannot silently not
run it; ``await_marker`` for the kill -9 tests."""

import os
import time

import pytest


def _on_ci():
    return os.environ.get("CI", "").strip().lower() in ("true", "1")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A test marked ``browser`` that skipped (no Chromium, in setup or in its body) fails under CI=true / CI=1.

    On a user's machine the skip stands (Chromium is optional there); .ci/run installs Chromium and sets
    CI=true, so a skip in CI means the browser test did not run, which is what the run must not hide.
    """
    rep = yield
    if rep.skipped and not hasattr(rep, "wasxfail") and item.get_closest_marker("browser") and _on_ci():
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = (f"the browser test was skipped ({reason.removeprefix('Skipped: ')}) "
                        f"but CI={os.environ['CI']} requires it to run: install Chromium "
                        "(Debian: apt-get install chromium; .ci/run does it when it is missing) or unset CI")
    return rep


@pytest.fixture
def await_marker():
    """``wait(proc, marker, what)``: block until the child ``proc`` creates the file ``marker``; fail naming
    ``what`` it did not reach (with its stderr) if it exits first or takes longer than 240 s (a cold numba
    cache on a loaded machine took > 60 s)."""

    def wait(proc, marker, what, *, timeout=240.0, poll=0.02):
        t0 = time.monotonic()
        while not marker.exists():
            if proc.poll() is not None or time.monotonic() - t0 > timeout:
                proc.kill()
                pytest.fail(f"the run did not reach {what}: {proc.communicate()[1][-2000:]}")
            time.sleep(poll)

    return wait
