"""Scene files: defaults, TOML round trip, validation messages."""

import dataclasses

import numpy as np
import pytest

from clisar.scene import DEFAULT_SCENE, Scene, SceneError, load_scene, scene_from_dict, scene_to_dict, scene_to_toml


def test_default_scene_round_trips_through_toml(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(scene_to_toml(DEFAULT_SCENE))
    again = load_scene(path)
    assert again == DEFAULT_SCENE
    path.write_text(scene_to_toml(again, comments=False))
    assert load_scene(path) == DEFAULT_SCENE


def test_changed_scene_round_trips(tmp_path):
    scene = DEFAULT_SCENE.replace(**{"noise.snr_db": 10.0, "aperture.pattern": "gaps", "imaging.methods": ["rd", "iadmm"],
                                     "imaging.iadmm.lam": 0.25, "target.orbit": "turntable", "scene.seed": 7})
    path = tmp_path / "s.toml"
    path.write_text(scene_to_toml(scene))
    assert load_scene(path) == scene
    assert scene.imaging.settings("iadmm")["lam"] == 0.25
    assert scene.imaging.settings("admm")["lam"] == scene.imaging.lam


def test_missing_keys_take_defaults(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[scene]\nname = "short"\n[noise]\nsnr_db = 3\n')
    scene = load_scene(path)
    assert scene.name == "short" and scene.noise.snr_db == 3.0
    assert scene.radar == DEFAULT_SCENE.radar


def test_default_scene_is_the_documented_one():
    s = DEFAULT_SCENE
    assert s.target.orbit == "tle" and "ISS" in s.target.tle and s.target.model == "builtin"
    assert s.target.scatterers == "edges" and s.target.amplitude == "uniform"
    assert s.aperture.pattern == "random" and s.aperture.missing_fraction == 0.6
    assert s.noise.model == "class_a" and s.noise.snr_db == -10.0
    assert s.imaging.methods == ("rd", "omp", "admm", "iadmm", "iadmm_lad") and s.imaging.lam == "auto"
    assert 8e9 <= s.radar.carrier_hz <= 12e9  # X band


@pytest.mark.parametrize("data,match", [
    ({"radar": {"n_freq": 64}}, r"radar.n_freq: unknown key; did you mean 'n_freqs'\?"),
    ({"raddar": {}}, r"raddar: unknown key; did you mean 'radar'\?"),
    ({"noise": {"model": "class-a"}}, r"noise.model: expected one of 'none', 'awgn', 'class_a', got 'class-a'; did you mean 'class_a'\?"),
    ({"radar": {"prf_hz": -1}}, r"radar.prf_hz: expected a value > 0, got -1.0"),
    ({"radar": {"n_pulses": 1.5}}, r"radar.n_pulses: expected an integer, got 1.5"),
    ({"radar": {"carrier_hz": "ten"}}, r"radar.carrier_hz: expected a number, got 'ten'"),
    ({"imaging": {"methods": ["rd", "iadm"]}}, r"imaging.methods: expected one of .* got 'iadm'; did you mean 'iadmm'\?"),
    ({"imaging": {"methods": []}}, r"imaging.methods: expected at least one of"),
    ({"imaging": {"omp": {"max_iters": 3}}}, r"imaging.omp.max_iters: unknown key; did you mean 'max_iter'\?"),
    ({"aperture": {"missing_fraction": 1.0}}, r"aperture.missing_fraction: expected a fraction in \[0, 1\), got 1.0"),
    ({"site": {"latitude_deg": 91}}, r"site.latitude_deg: expected a value <= 90, got 91.0"),
    ({"noise": {"A": 0}}, r"noise.A: expected a value > 0, got 0.0"),
    ({"target": {"model": "/no/such/mesh.stl"}}, r"target.model: '/no/such/mesh.stl' is neither \"builtin\" nor an existing mesh file"),
    ({"target": {"tle_file": "/no/such.tle"}}, r"target.tle_file: '/no/such.tle' is not a readable file"),
    ({"target": {"attitude": "spin"}}, r"target.spin_rate_deg_s: attitude = spin needs a non-zero rate"),
    ({"target": {"spin_axis": [1, 2]}}, r"target.spin_axis: expected three numbers"),
    ({"radar": 3}, r"radar: expected a table of keys, got 3"),
])
def test_validation_names_the_key(data, match):
    with pytest.raises(SceneError, match=match):
        scene_from_dict(data)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(SceneError, match="cannot be read"):
        load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[radar\nn_freqs = 3\n")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(bad)


def test_relative_paths_resolve_against_the_scene_file(tmp_path):
    from clisar.models import export_model

    export_model(tmp_path / "sat.stl")
    (tmp_path / "s.toml").write_text('[target]\nmodel = "sat.stl"\n')
    scene = load_scene(tmp_path / "s.toml")
    assert scene.target.model == str(tmp_path / "sat.stl")


def test_scene_dict_layout():
    d = scene_to_dict(DEFAULT_SCENE)
    assert set(d["scene"]) == {"name", "seed", "device"}
    assert scene_from_dict(d) == DEFAULT_SCENE
    assert isinstance(dataclasses.replace(DEFAULT_SCENE, name="x"), Scene)


def test_written_scenes_carry_the_tle_text_they_used(tmp_path):
    """A TLE file of several satellites, one picked by name: the written scene holds that TLE as
    text and needs neither the file nor the name."""
    from clisar.data import ISS_TLE
    from clisar.orbit import Satellite
    from clisar.scene import portable_scene, scene_to_toml

    iss = Satellite.from_tle(ISS_TLE)
    other = ISS_TLE.replace("ISS (ZARYA)", "DECOY").replace(iss.line1, iss.line1)
    (tmp_path / "many.tle").write_text(other + "\n" + ISS_TLE + "\n")
    scene = DEFAULT_SCENE.replace(**{"target.tle_file": str(tmp_path / "many.tle"), "target.tle_name": "ISS (ZARYA)"})
    portable, beside = portable_scene(scene)
    assert beside == {} and portable.target.tle_file == "" and portable.target.tle_name == ""
    (tmp_path / "many.tle").unlink()
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "scene.toml").write_text(scene_to_toml(portable))
    again = load_scene(tmp_path / "w" / "scene.toml")
    sat = Satellite.from_tle(again.target.tle)
    assert (sat.name, sat.line1, sat.line2) == (iss.name, iss.line1, iss.line2)


def test_scenes_are_immutable_and_replace_validates():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_SCENE.noise.snr_db = 5.0
    assert isinstance(DEFAULT_SCENE.imaging.methods, tuple)  # no list to append to either
    changed = DEFAULT_SCENE.replace(**{"noise.snr_db": 5.0, "imaging.methods": ["rd"]})
    assert changed.noise.snr_db == 5.0 and changed.imaging.methods == ("rd",) and DEFAULT_SCENE.noise.snr_db == -10.0
    with pytest.raises(SceneError, match=r"noise.model: expected one of 'none', 'awgn', 'class_a', got 'gauss'"):
        DEFAULT_SCENE.replace(**{"noise.model": "gauss"})
    with pytest.raises(SceneError, match=r"target.model_sha256: expected 64 hexadecimal digits"):
        DEFAULT_SCENE.replace(**{"target.model_sha256": "abc"})


def test_presets_give_square_cells_over_the_satellite(tmp_path):
    """clisar scene init --preset: each radar's cells are square on the default pass, its window
    covers the built-in satellite, and the migration warning fires exactly where the preset says
    range-Doppler no longer holds (ku, w)."""
    from clisar import cli
    from clisar.pipeline import simulate

    for name, cell_m, migrates in (("x", 0.375, False), ("ku", 0.0714, True), ("w", 0.0187, True)):
        path = tmp_path / f"{name}.toml"
        assert cli.main(["scene", "init", "--preset", name, str(path), "-q"]) == 0
        scene = load_scene(path).replace(**{"imaging.methods": ["rd"], "noise.model": "none"})
        sim = simulate(scene)
        g = sim.geometry
        assert abs(g.range_resolution_m / cell_m - 1) < 0.01
        assert abs(g.cross_range_resolution_m / g.range_resolution_m - 1) < 0.05, name
        assert min(np.ptp(g.range_axis_m), np.ptp(g.cross_range_axis_m)) > 14.0
        assert any("migrate through" in w for w in sim.warnings) == migrates, (name, sim.warnings)
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["scene", "init", "--preset", "ka"])
