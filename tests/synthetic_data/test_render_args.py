"""`granflow render`: 0 is not "the default" (--fps 0 used to become 2333 Hz, --frames 0 forty frames)."""

import pytest

from synthetic_data.workflows.cli import main


@pytest.mark.parametrize("args, says", [
    (["--fps", "0"], "--fps 0: give the camera frame rate in Hz (> 0)"),
    (["--fps", "-5"], "--fps -5: give the camera frame rate"),
    (["--fps", "nan"], "--fps nan: give the camera frame rate"),
    (["--frames", "0"], "--frames 0: give the number of frames to render (>= 1)"),
])
def test_zero_and_negative_are_refused(tmp_path, capsys, args, says):
    out = tmp_path / "v"
    assert main(["render", "demo-scene", "-o", str(out), "-q"] + args) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"granflow render: error: {err.split('error: ', 1)[1]}" and says in err and "\n" not in err
    assert not out.exists()
