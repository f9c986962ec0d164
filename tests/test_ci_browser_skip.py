"""tests/conftest.py: under CI=true a skipped browser test fails the run; elsewhere, and other tests, skips stand."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DUMMY = '''
import pytest

@pytest.mark.browser
@pytest.mark.skipif(True, reason="headless Chromium is not installed")
def test_marked_skipif():
    pass

@pytest.mark.browser
def test_marked_skips_in_body():
    pytest.skip("no browser here")

@pytest.mark.skipif(True, reason="not a browser test")
def test_other_skip():
    pass
'''


def _run(tmp_path, ci):
    shutil.copy(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    browser: needs headless Chromium\n")
    (tmp_path / "test_dummy.py").write_text(DUMMY)
    env = {k: v for k, v in os.environ.items() if k != "CI"} | ({} if ci is None else {"CI": ci})
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", str(tmp_path)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("ci", ["TRUE", "1"])
def test_skipped_browser_test_fails_under_ci(tmp_path, ci):
    res = _run(tmp_path, ci)
    assert res.returncode == 1, res.stdout
    assert res.stdout.count(f"but CI={ci} requires it to run: install Chromium") >= 2, res.stdout
    assert "the browser test was skipped (headless Chromium is not installed)" in res.stdout
    assert "the browser test was skipped (no browser here)" in res.stdout
    assert "SKIPPED [1] test_dummy.py" in res.stdout and "not a browser test" in res.stdout  # others still skip


@pytest.mark.parametrize("ci", [None, "0"])
def test_skip_stands_off_ci(tmp_path, ci):
    res = _run(tmp_path, ci)
    assert res.returncode == 0, res.stdout
    assert "3 skipped" in res.stdout and "requires it to run" not in res.stdout
