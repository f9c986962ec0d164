"""The scene schema: every key's TOML type, unit and range checked, one line naming file, key and value."""

import dataclasses

import pytest

from dem.scene import SCHEMA, SECTIONS, SceneError, list_scenes, load_scene, make_scene


def test_schema_covers_every_key_and_the_defaults_pass():
    for sec, cls in SECTIONS.items():
        assert set(SCHEMA[sec]) == {f.name for f in dataclasses.fields(cls)}, sec
    make_scene({})  # every default is inside its range
    for name in list_scenes():  # and so is every shipped scene
        load_scene(name)


@pytest.mark.parametrize("toml, match", [
    ('[contact]\ne_n = "0.5"', r"bad\.toml: \[contact\] e_n must be a number in \(0, 1\], got the string '0\.5' "
                               r"\(write the number without quotes: 0\.5\)\."),
    ('[bed]\ndiameters = ["4.3mm", "6mm"]', r"\[bed\] diameters must be a list of numbers in metres.*got the string "
                                            r"'4\.3mm' at position 1.*write '4\.3mm' as 0\.0043"),
    ("[contact]\nmu = [0.8]", r"\[contact\] mu must be a number in \[0, 10\), got the list \[0\.8\] "
                              r"\(write 0\.8 without the brackets\)"),
    ("[bed]\nwidth = true", r"\[bed\] width must be a number in metres, in \(0, 100\].*got the boolean true"),
    ('[bed]\nwidth = "90 cm"', r"write '90 cm' as 0\.9"),
    ("[bed]\ndiameters = 0.005", r"got 0\.005 \(write \[0\.005\] for a single value\)"),
    ("[bed]\ndiameters = []", r"\[bed\] diameters must be a list"),
    ('[bed]\nfractions = [0.5, "a"]', r"\[bed\] fractions .* got the string 'a' at position 2"),
    ("[intruder]\nshape = 3", r"\[intruder\] shape must be one of 'disk', 'ogive', got 3"),
    ("[run]\nframes_per_chunk = 2.0", r"frames_per_chunk must be a whole number >= 1, got 2\.0 \(write 2 without"),
    ("[preparation]\nseed = -1", r"\[preparation\] seed must be a whole number >= 0, got -1\."),
    ("[preparation]\ndrag = inf", r"\[preparation\] drag must be a number in 1/s, in \[0, 1e\+09\], got inf"),
    ("[contact]\ne_n = nan", r"\[contact\] e_n must be a number in \(0, 1\], got nan"),
    ("[bed]\nwidth = 1979-05-27", r"got the date 1979-05-27"),
    ('[contact]\nv_f = "300 m/s"', r"v_f must be a number in m/s.*write the value in m/s without quotes"),
    ("[contact]\nv_f = 1e300", r"v_f must be a number in m/s, in \(0, 100000\], got 1e\+300"),
    ("[walls]\ndiameter = [1, 2]", r"\[walls\] diameter must be a number in metres"),
])
def test_wrong_types_and_ranges_are_one_line_errors(tmp_path, toml, match):
    p = tmp_path / "bad.toml"
    p.write_text(toml + "\n")
    with pytest.raises(SceneError, match=match) as info:
        load_scene(p)
    assert "\n" not in str(info.value) and str(p) in str(info.value)


def test_not_utf8_and_none_for_optional_keys(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe[bed]\n")
    with pytest.raises(SceneError, match=r"bin\.toml: not a text file in UTF-8"):
        load_scene(p)
    sc = load_scene("test_small")
    assert sc.replace(contact={"v_f": None, "k_n": 2e5}).contact.k_n == 2e5  # None: an optional key left out
    with pytest.raises(SceneError, match=r"\[bed\] width must be a number.*got nothing \(None\)"):
        sc.replace(bed={"width": None})


def test_good_values_unchanged_by_the_schema():
    sc = make_scene({"bed": {"width": 1, "diameters": [0.004, 0.006]}, "preparation": {"seed": 3}})
    assert sc.bed.width == 1.0 and isinstance(sc.bed.width, float)
    assert sc.bed.diameters == (0.004, 0.006) and sc.preparation.seed == 3
