"""Suite-wide pytest hooks: under CI a skipped browser test is a failure, so CI cannot silently not run it."""

import os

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
