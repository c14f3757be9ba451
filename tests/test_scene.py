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
    ({"target": {"spin_axis": [1, 2]}}, r"target.spin_axis: expected three finite numbers \(a body axis\)"),
    ({"target": {"spin_axis": [float("nan"), 0, 1]}}, r"target.spin_axis: expected three finite numbers .* \[nan, 0, 1\]"),
    ({"motion": {"velocity_error_m_s": [0, float("inf"), 0]}}, r"motion.velocity_error_m_s: expected a list of finite "
                                                               r"numbers, got \[0, inf, 0\]"),
    ({"motion": {"range_drift_m": [0.1, float("nan")]}}, r"motion.range_drift_m: expected a list of finite numbers"),
    ({"target": {"orientation_deg": [0, float("nan"), 90]}}, r"target.orientation_deg: expected three finite angles"),
    ({"interval": {"max_epoch_days": 0}}, r"interval.max_epoch_days: expected a value > 0, got 0.0"),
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
    covers the built-in satellite, and the satellite migrates beyond one cell exactly where the
    preset says range-Doppler no longer holds (ku, w): there the preset's own formation ("auto")
    raises no migration warning, formation "rd" does."""
    from clisar import cli
    from clisar.pipeline import simulate

    for name, cell_m, migrates in (("x", 0.375, False), ("ku", 0.0714, True), ("w", 0.0187, True)):
        path = tmp_path / f"{name}.toml"
        assert cli.main(["scene", "init", "--preset", name, str(path), "-q"]) == 0
        scene = load_scene(path).replace(**{"noise.model": "none"})
        assert scene.imaging.formation == "auto"  # rd where nothing migrates beyond a cell
        sim = simulate(scene)
        g = sim.geometry
        assert abs(g.range_resolution_m / cell_m - 1) < 0.01
        assert abs(g.cross_range_resolution_m / g.range_resolution_m - 1) < 0.05, name
        assert min(np.ptp(g.range_axis_m), np.ptp(g.cross_range_axis_m)) > 14.0
        assert g.migration.exceeds_one_cell == migrates, name
        assert not any("migrate through" in w for w in sim.warnings), (name, sim.warnings)
        on_rd = scene.replace(**{"imaging.formation": "rd"}).imaging.migration_warning(g)
        assert (on_rd is not None) == migrates, (name, on_rd)
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["scene", "init", "--preset", "ka"])


def test_a_preset_warns_of_migration_only_where_its_formation_suffers(tmp_path, capsys):
    """The Ku preset writes imaging.formation = "auto" with methods that "auto" images on the polar
    model: a run of the written file warns of no migration; the same file with formation "rd", or
    with omp (which "auto" keeps on the range-Doppler model), warns and names what suffers."""
    from clisar import cli

    path = tmp_path / "ku.toml"
    assert cli.main(["scene", "init", "--preset", "ku", str(path)]) == 0
    text = path.read_text()
    assert 'formation = "auto"' in text and 'methods = ["rd", "admm", "iadmm"]' in text
    assert "(the migration warning)" not in text  # the preset no longer announces a warning of its own

    def run(name, **changes):
        scene = load_scene(path).replace(**{"imaging.methods": ["rd"], "noise.model": "none", **changes})
        (tmp_path / f"{name}.toml").write_text(scene_to_toml(scene))
        code = cli.main(["run", str(tmp_path / f"{name}.toml"), "--out", str(tmp_path / name), "-q"])
        err = capsys.readouterr().err
        assert code == 0, err
        return [line for line in err.splitlines() if "migrate through" in line]

    assert run("auto") == []
    on_rd = run("rd", **{"imaging.formation": "rd"})
    assert len(on_rd) == 1 and 'imaging.formation = "rd": rd)' in on_rd[0] and "12." in on_rd[0]
    scene = load_scene(path).replace(**{"imaging.methods": ["rd", "omp"]})
    from clisar.pipeline import simulate

    sim = simulate(scene.replace(**{"noise.model": "none"}))
    (warning,) = [w for w in sim.warnings if "migrate through" in w]
    assert "omp image on the range-Doppler model even with imaging.formation = \"auto\"" in warning
    assert warning.split("; ")[1].startswith("omp image")  # rd itself images on the polar model there


def test_joint_autofocus_images_on_range_doppler_and_is_warned_of_so():
    """autofocus = "joint" fits its phase on the range-Doppler model: its settings carry no
    formation (rd), so the pipeline's reference solves match it and the migration warning names
    it even under formation "auto", which would otherwise put admm on the polar model."""
    from types import SimpleNamespace

    geom = SimpleNamespace(migration=SimpleNamespace(exceeds_one_cell=True, describe=lambda: "scatterers migrate"))
    im = DEFAULT_SCENE.replace(**{"imaging.methods": ["admm", "iadmm"], "imaging.formation": "auto"}).imaging
    assert im.settings("admm")["formation"] == "auto" and im.migration_warning(geom) is None
    joint = DEFAULT_SCENE.replace(**{"imaging.methods": ["admm", "iadmm"], "imaging.autofocus": "joint"}).imaging
    assert "formation" not in joint.settings("admm") and joint.settings("admm")["autofocus"] == "joint"
    assert "admm, iadmm image on the range-Doppler model" in joint.migration_warning(geom)
