"""Scene files: shipped scenes load, unknown keys and bad values are errors naming key and file."""

import math

import pytest

from dem.scene import SceneError, list_scenes, load_scene, make_scene
from dem.stability import StabilityError, choose_dt, stable_fraction, stiffest_collision_time


def test_shipped_scenes_load_and_cover_the_paper():
    names = list_scenes()
    paper = [n for n in names if n.startswith("paper_")]
    assert len(paper) == 12
    for r in ("R318", "R635", "R1015", "ogive465"):
        for m in ("linear", "hertz", "frictionless"):
            sc = load_scene(f"paper_{r}_{m}")
            assert sc.bed.width == 0.9 and sc.bed.depth == 0.9 and sc.intruder.v0 == 4.0  # deep: docs/physics.md §1
            assert (sc.contact.mu == 0) == (m == "frictionless")
            assert sc.contact.model == ("hertz" if m == "hertz" else "linear")
    assert load_scene("paper_ogive465_linear").intruder.shape == "ogive"
    assert "demo" in names


def test_default_stiffness_matches_physics_md():
    sc = load_scene("paper_R635_linear")
    assert sc.k_n == pytest.approx(9e6, rel=0.05)  # k_n ~ 1e7
    assert sc.tau_c == pytest.approx(17e-6, rel=0.03)  # tau_c ~ 17 us
    assert sc.tau_c == pytest.approx(sc.d_mean / 300.0, rel=1e-9)  # v_f = 300 m/s
    assert sc.grain_masses[1] == pytest.approx(1.08e-4, rel=0.01)  # a 6 mm disk ~ 0.1 g


def test_stiffness_options_agree():
    base = load_scene("test_small")
    m, d = base.m_mean, base.d_mean
    k_lin = base.replace(contact={"v_f": None, "k_n": 2.0e5})
    f1 = 2.0e5 * m * 9.81 / d * 0.01 * d  # force at 1 % compression of that linear law
    assert k_lin.k * 0.01 * d == pytest.approx(f1, rel=1e-12)  # k = k_n m g / d (docs/physics.md §2)
    by_force = base.replace(contact={"v_f": None, "force_1pct": f1})
    assert by_force.k_n == pytest.approx(2.0e5, rel=1e-12)
    hertz = base.replace(contact={"v_f": None, "force_1pct": f1, "model": "hertz"})
    assert hertz.k_n / by_force.k_n == pytest.approx(14.14, rel=1e-3)  # docs/physics.md: ~14 times
    with pytest.raises(SceneError, match="only one of"):
        base.replace(contact={"k_n": 1e5})  # v_f already given


def test_unknown_key_names_key_and_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[bed]\nwidht = 0.3\n")
    with pytest.raises(SceneError, match=r"bad\.toml.*'widht'.*\[bed\]"):
        load_scene(p)
    p.write_text("[beds]\nwidth = 0.3\n")
    with pytest.raises(SceneError, match=r"bad\.toml.*unknown table \[beds\]"):
        load_scene(p)


@pytest.mark.parametrize("section, key, value, match", [
    ("bed", "width", -1.0, "width"),
    ("bed", "fractions", [0.3, 0.3], "fractions"),
    ("contact", "model", "hooke", "model"),
    ("contact", "e_n", 1.5, "e_n"),
    ("contact", "ending", "never", "ending"),
    ("intruder", "shape", "cone", "shape"),
    ("intruder", "tail_length", 0.1, "tail_length"),
    ("run", "stop", "never", "stop"),
    ("preparation", "gamma", 50.0, "gamma"),
])
def test_bad_values_are_rejected_with_the_key(section, key, value, match):
    with pytest.raises(SceneError, match=match):
        make_scene({section: {key: value}}, name="x")


def test_missing_scene_file_lists_the_shipped_ones(tmp_path):
    with pytest.raises(FileNotFoundError, match="demo"):
        load_scene(tmp_path / "nope.toml")


def test_shipped_name_not_hidden_by_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "demo").mkdir()                 # e.g. the output folder of `granflow demo -o demo`
    monkeypatch.chdir(tmp_path)
    assert load_scene("demo").name == "demo"
    with pytest.raises(FileNotFoundError, match="a folder, not a scene file"):
        load_scene(tmp_path / "demo")


def test_time_step_refused_beyond_stability_with_safe_value(caplog):
    sc = load_scene("test_small")
    bound = stable_fraction(sc)
    assert bound == pytest.approx(2 / (math.pi * math.sqrt(3 * 6 / 7)), rel=1e-9)
    assert choose_dt(sc) == pytest.approx(0.02 * stiffest_collision_time(sc), rel=1e-12)
    with pytest.raises(StabilityError, match=r"dt_fraction <= 0\.22"):
        choose_dt(sc, fraction=0.5)
    with caplog.at_level("WARNING"):
        choose_dt(sc, fraction=0.2)
    assert "fewer than" in caplog.text
    frictionless = sc.replace(contact={"mu": 0.0}, walls={"mu": 0.0})
    assert stable_fraction(frictionless) == pytest.approx(2 / math.pi)
