"""Bad input and faults, as a user meets them through the command line: every case ends with exit
code 2, one message naming the file, argument or dotted scene key, no traceback, and nothing
written (or the previous outputs intact). Each case is checked before any simulation runs, so
these tests are fast."""

import errno
import json
import os
import subprocess

import numpy as np
import pytest

from clisar import cli
from clisar.outputs import MANIFEST, OutputFolder

# a small scene: every case below fails before any work, and the ones that run stay quick
SMALL = ("[radar]\nn_freqs = 32\nn_pulses = 32\nbandwidth_hz = 0.25e9\nprf_hz = 20.0\n"
         "[target]\norbit = \"turntable\"\n[imaging]\nmethods = [\"rd\"]\n")


def _scene(tmp_path, text, name="scene.toml"):
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def _run(capsys, *args):
    code = cli.main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def _refused(capsys, *args, key, quiet=True):
    code, out, err = _run(capsys, *args, *(("--quiet",) if quiet else ()))
    assert code == 2, (code, out, err)
    assert key in err, err
    assert "Traceback" not in err and "internal error" not in err, err
    assert err.count("clisar: error:") == 1
    return err


def _nothing_written(tmp_path, keep=("scene.toml",)):
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep)


# ---------------------------------------------------------------------------------------------
# scene keys
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, key", [
    ('[target]\ntle = """ISS (ZARYA)\n1 25544U 98067A   25026.23380719  .00020196  00000+0  35577-3 0  9991\n'
     '2 25544  51.6390 234.4412 0002406 117.3532 242.7713 15.49811457493130\n"""\n', "target.tle"),
    ("[site]\nmin_elevation_deg = -3.0\n", "site.min_elevation_deg"),
    ("[radar]\nn_freqs = 1\n", "radar.n_freqs"),
    ("[noise]\nA = 1e9\n", "noise.A"),
    ('[target]\nattitude = "spin"\nspin_rate_deg_s = 1.0\nspin_axis = [0.0, 0.0, 0.0]\n', "target.spin_axis"),
    ('[target]\nattitude = "spin"\nspin_rate_deg_s = 1.0\nspin_axis = [nan, 0.0, 1.0]\n', "target.spin_axis"),
    ('[target]\norientation_deg = [0.0, inf, 90.0]\n', "target.orientation_deg"),
    ('[motion]\nvelocity_error_m_s = [nan, 0.0, 0.0]\n', "motion.velocity_error_m_s"),
    ("[radar]\ncarrier_hz = 1e8\nbandwidth_hz = 5e8\n", "radar.bandwidth_hz"),
    ('[interval]\nstart_utc = "2027-01-28T11:40:00Z"\n', "interval.start_utc"),
    ('name = "a"\n[scene]\nname = "b"\n', "scene.name"),
])
def test_each_message_names_the_scene_key(tmp_path, capsys, text, key):
    scene = _scene(tmp_path, text)
    _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key=key)
    _nothing_written(tmp_path)


def test_the_mkl_fft_without_its_extra(tmp_path, capsys, monkeypatch):
    """imaging.fft = "mkl" where mkl_fft is not installed: refused at validation, naming the key
    and the extra to install."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mkl_fft" else real(name, *a))
    scene = _scene(tmp_path, '[imaging]\nfft = "mkl"\n')
    err = _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key="imaging.fft")
    assert "clisar[mkl]" in err
    _nothing_written(tmp_path)


def test_a_scene_file_that_is_not_utf8(tmp_path, capsys):
    scene = _scene(tmp_path, b"[radar]\nn_freqs = 64 # \xe9t\xe9\n")
    _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key=str(scene))
    _nothing_written(tmp_path)


def test_device_errors_say_where_the_selection_came_from(tmp_path, capsys, monkeypatch):
    scene = _scene(tmp_path, SMALL)
    monkeypatch.setenv("CLISAR_DEVICE", "no-such-device")
    _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key="CLISAR_DEVICE")
    monkeypatch.delenv("CLISAR_DEVICE")
    _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), "--device", "no-such-device", key="--device")
    _scene(tmp_path, SMALL + '[scene]\ndevice = "no-such-device"\n')
    _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key="scene.device")
    _nothing_written(tmp_path)


# ---------------------------------------------------------------------------------------------
# output folders: checked before any work
# ---------------------------------------------------------------------------------------------
def _no_simulation(monkeypatch):
    """Make any simulation fail loudly: a refusal must come before one starts."""
    import clisar.pipeline

    def simulate(*args, **kwargs):
        raise AssertionError("the simulation started before the input was refused")

    monkeypatch.setattr(clisar.pipeline, "simulate", simulate)


def test_out_that_is_a_file_or_under_a_file(tmp_path, capsys, monkeypatch):
    scene = _scene(tmp_path, SMALL)
    (tmp_path / "afile").write_text("x")
    _no_simulation(monkeypatch)  # refused up front, not after the run
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub"):
        _refused(capsys, "run", str(scene), "--out", str(out), key="out:")
    assert (tmp_path / "afile").read_text() == "x"


def test_a_stale_tle_names_the_key_that_accepts_it(tmp_path, capsys):
    """A pass search far from the TLE epoch is refused naming interval.max_epoch_days, and with
    that key raised the run is accepted; a search that starts inside the limit but would run past
    it stops there and says so; clisar passes names its --max-epoch-days."""
    tle = SMALL.replace('[target]\norbit = "turntable"\n', "")
    scene = _scene(tmp_path, tle + '[interval]\nsearch_from_utc = "2025-03-28T00:00:00Z"\n')  # 61 days after
    err = _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key="interval.search_from_utc")
    assert "raise interval.max_epoch_days" in err
    _scene(tmp_path, tle + '[interval]\nsearch_from_utc = "2025-03-28T00:00:00Z"\nmax_epoch_days = 90.0\n')
    code, out, err = _run(capsys, "run", str(scene), "--out", str(tmp_path / "out"), "--quiet")
    assert code == 0, err
    assert "propagating 6" in err  # accepted, with the epoch warning of its larger errors
    # 29.9 days after the epoch: the first pass lies past the 30-day limit
    _scene(tmp_path, tle + '[interval]\nsearch_from_utc = "2025-02-25T03:00:00Z"\n')
    err = _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out2"), key="interval.max_epoch_days")
    assert "where the search stops" in err
    _scene(tmp_path, tle + '[interval]\nsearch_from_utc = "2025-02-25T03:00:00Z"\nmax_epoch_days = 32.0\n')
    assert _run(capsys, "run", str(scene), "--out", str(tmp_path / "out2"), "--quiet")[0] == 0
    err = _refused(capsys, "passes", "--start", "2025-06-01T00:00Z", "--hours", "2", key="--max-epoch-days",
                   quiet=False)
    assert "raise --max-epoch-days" in err and "125.85 days" in err
    code, out, err = _run(capsys, "passes", "--start", "2025-06-01T00:00Z", "--hours", "2", "--max-epoch-days", "200")
    assert code == 0 and "passes of ISS" in out, err


def _read_only(monkeypatch, where: str):
    """Make the probe (where="probe") or the lock file (where="lock") of an output folder fail
    as on a read-only file system (EROFS): root writes into any folder whatever its mode."""
    import tempfile

    from clisar import _lock, outputs

    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    if where == "probe":
        real = tempfile.mkdtemp
        monkeypatch.setattr(outputs.tempfile, "mkdtemp",
                            lambda *a, **kw: refuse() if kw.get("prefix") == ".clisar-probe-" else real(*a, **kw))
    else:
        monkeypatch.setattr(_lock.FileLock, "acquire", refuse)  # open(path, "a+") fails there


@pytest.mark.parametrize("where", ["probe", "lock"])
def test_out_on_a_read_only_file_system(tmp_path, capsys, monkeypatch, where):
    """EROFS where the folder is probed or its lock taken: exit 2 naming the folder and what was
    expected, before any simulation, nothing left behind."""
    scene = _scene(tmp_path, SMALL)
    _read_only(monkeypatch, where)
    _no_simulation(monkeypatch)
    out = tmp_path / "sub" / "out"
    err = _refused(capsys, "run", str(scene), "--out", str(out), key=f"out: cannot write {str(out)!r}")
    assert "read-only file system" in err and "expected a folder where clisar can create files" in err
    _nothing_written(tmp_path)


@pytest.fixture
def mounts(tmp_path):
    """mount(TARGET, *options) a tmpfs (skips where mounting is not permitted); all unmounted
    afterwards, innermost first."""
    done = []

    def mount(target, *options):
        target.mkdir(exist_ok=True)
        r = subprocess.run(["mount", "-t", "tmpfs", *(("-o", ",".join(options)) if options else ()), "tmpfs",
                            str(target)], capture_output=True, text=True, timeout=30)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
        done.append(target)

    yield mount
    for target in reversed(done):
        subprocess.run(["umount", str(target)], capture_output=True, timeout=30)


@pytest.mark.skipif(os.name != "posix" or not os.path.exists("/bin/mount"), reason="POSIX mounts")
def test_out_on_a_real_read_only_mount(tmp_path, capsys, monkeypatch, mounts):
    """A read-only tmpfs with a writable one mounted inside: --out under the read-only tree, and
    --out the writable mount point itself (whose parent holds the lock and the temporary sibling,
    and which cannot be renamed), are refused with exit 2 naming the folder; a folder inside the
    writable mount is fine."""
    scene = _scene(tmp_path, SMALL)
    ro = tmp_path / "ro"
    mounts(ro)
    (ro / "rw").mkdir()
    r = subprocess.run(["mount", "-o", "remount,ro", str(ro)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    mounts(ro / "rw")
    _no_simulation(monkeypatch)
    err = _refused(capsys, "run", str(scene), "--out", str(ro / "out"), key=f"{str(ro)!r} is on a read-only file system")
    assert str(ro / "out") in err
    err = _refused(capsys, "run", str(scene), "--out", str(ro / "rw"), "--force", key="is a mount point")
    assert str(ro / "rw") in err
    code, out, err = _run(capsys, "run", str(scene), "--out", str(ro / "rw" / "out"), "--dry-run")
    assert code == 0 and "fits this machine" in out, err
    assert sorted(os.listdir(ro)) == ["rw"] and os.listdir(ro / "rw") == []


@pytest.mark.skipif(os.name != "posix", reason="POSIX file systems")
def test_out_that_cannot_be_written(tmp_path, capsys):
    scene = _scene(tmp_path, SMALL)
    err = _refused(capsys, "run", str(scene), "--out", "/proc/clisar-out", key="out:")
    assert "cannot write" in err
    if os.geteuid() != 0:  # root may write into a read-only folder
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            _refused(capsys, "run", str(scene), "--out", str(ro / "out"), key="out:")
        finally:
            ro.chmod(0o755)


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    scene = _scene(tmp_path, SMALL)
    out = tmp_path / "out"
    holder = OutputFolder(out).check()
    try:
        err = _refused(capsys, "run", str(scene), "--out", str(out), key=str(out))
        assert "being written by process" in err and str(os.getpid()) in err
    finally:
        holder.abort()
    assert not out.exists() and not list(tmp_path.glob(".out.clisar-*"))


def test_force_replaces_the_previous_run_and_never_mixes(tmp_path, capsys):
    scene = _scene(tmp_path, SMALL.replace('methods = ["rd"]', 'methods = ["rd", "admm"]'))
    out = tmp_path / "out"
    assert _run(capsys, "run", str(scene), "--out", str(out), "--quiet")[0] == 0
    assert (out / "image_admm.png").is_file()
    _refused(capsys, "run", str(scene), "--out", str(out), key="not empty")
    _scene(tmp_path, SMALL)  # rd only now
    assert _run(capsys, "run", str(scene), "--out", str(out), "--quiet", "--force")[0] == 0
    assert not (out / "image_admm.png").exists()  # nothing stale beside the new report
    report = json.loads((out / "report.json").read_text())
    assert list(report["methods"]) == ["rd"]
    listed = {f["name"] for f in json.loads((out / MANIFEST).read_text())["files"]}
    assert listed | {MANIFEST} == {p.name for p in out.iterdir()}
    assert not list(tmp_path.glob(".out.clisar-*"))
    # files clisar did not write are never replaced
    (out / "notes.txt").write_text("mine")
    err = _refused(capsys, "run", str(scene), "--out", str(out), "--force", key="notes.txt")
    assert "did not write" in err and (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("fault", ["interrupt", "disk full"])
def test_a_failure_while_writing_leaves_the_previous_outputs(tmp_path, capsys, monkeypatch, fault):
    from clisar import outputs

    scene = _scene(tmp_path, SMALL)
    out = tmp_path / "out"
    assert _run(capsys, "run", str(scene), "--out", str(out), "--quiet")[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real = outputs._write_synced
    calls = []

    def failing(path, data):
        calls.append(path.name)
        if len(calls) == 3:
            if fault == "interrupt":
                raise KeyboardInterrupt
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data)

    monkeypatch.setattr(outputs, "_write_synced", failing)
    code, _, err = _run(capsys, "run", str(scene), "--out", str(out), "--quiet", "--force")
    if fault == "interrupt":
        assert code == 130
    else:
        assert code == 2 and "no space left" in err and str(out) in err and "MiB" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the previous run, whole
    assert not list(tmp_path.glob(".out.clisar-*"))  # no temporary folder, no lock left


def test_a_crash_between_the_renames_is_finished_by_the_next_run(tmp_path):
    out = tmp_path / "out"
    folder = OutputFolder(out).check()
    folder.write({"report.json": b"{}"})
    os.replace(folder._tmp, tmp_path / ".out.clisar-tmp-crashed")  # as if killed before the rename
    folder._tmp = None
    folder.abort()
    assert not out.exists()
    OutputFolder(out, force=True).check().abort()  # the next writer completes the commit first
    assert (out / "report.json").read_bytes() == b"{}" and not list(tmp_path.glob(".out.clisar-*"))


def test_scene_init_into_a_missing_folder(tmp_path, capsys):
    _refused(capsys, "scene", "init", str(tmp_path / "nope" / "scene.toml"), key="nope", quiet=False)
    assert not (tmp_path / "nope").exists()


# ---------------------------------------------------------------------------------------------
# memory: refused before any work
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text", ["[radar]\nn_pulses = 1000000\n",
                                  '[radar]\nn_pulses = 1000000\nn_freqs = 65536\n[target]\norbit = "turntable"\n'])
def test_a_scene_too_large_for_this_machine(tmp_path, capsys, monkeypatch, text):
    scene = _scene(tmp_path, text)
    _no_simulation(monkeypatch)  # refused by the plan, before any array is made
    err = _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key="radar.n_pulses")
    assert "GiB" in err and "CLISAR_MEMORY_FRACTION" in err
    _nothing_written(tmp_path)


def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path, capsys):
    scene = _scene(tmp_path, SMALL)
    code, out, err = _run(capsys, "run", str(scene), "--out", str(tmp_path / "out"), "--dry-run")
    assert code == 0, err
    assert "32 frequencies × 32 pulses" in out and "total (estimate)" in out and "fits this machine" in out
    # each method's imaging plan: the device memory of one problem
    from clisar.pipeline import imaging_plan_bytes
    from clisar.scene import load_scene

    plans = out[out.index("imaging plans (device memory per method, one problem):"):].splitlines()
    sizes = imaging_plan_bytes(load_scene(scene))
    assert sizes and all(b > 0 for b, _ in sizes.values())
    for label in sizes:
        assert any(line.split()[:1] == [label] and "MiB" in line for line in plans[1:]), (label, plans)
    _nothing_written(tmp_path)


# ---------------------------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------------------------
def _mesh_scene(tmp_path, mesh_name, extra=""):
    return _scene(tmp_path, SMALL.replace('orbit = "turntable"\n', f'orbit = "turntable"\nmodel = "{mesh_name}"\n{extra}'))


@pytest.mark.parametrize("name, content, words", [
    ("nan.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 2 3 4\nf 1 3 5\n", "non-finite"),
    ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n", "degenerate"),
    ("short.stl", "solid x\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n", "corrupt or unsupported"),
    ("noise.ply", "", "corrupt or unsupported"),
])
def test_bad_meshes_name_the_file(tmp_path, capsys, name, content, words):
    path = tmp_path / name
    if name == "noise.ply":
        path.write_bytes(np.random.default_rng(0).bytes(4000))
    else:
        path.write_text(content)
    scene = _mesh_scene(tmp_path, name)
    err = _refused(capsys, "run", str(scene), "--out", str(tmp_path / "out"), key="target.model")
    assert name in err and words in err and "ModuleNotFoundError" not in err
    assert not (tmp_path / "out").exists()


def test_a_text_mesh_with_a_latin1_comment_is_read(tmp_path, capsys):
    (tmp_path / "tet.obj").write_bytes("# pi\xe8ce \xe9tudi\xe9e\nv 0 0 0\nv 2 0 0\nv 0 2 0\nv 0 0 2\n"
                                       "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n".encode("latin-1"))
    scene = _mesh_scene(tmp_path, "tet.obj", 'scatterers = "vertices"\nvisibility = "none"\n')
    code, out, err = _run(capsys, "run", str(scene), "--out", str(tmp_path / "out"), "--dry-run")
    assert code == 0, err


# ---------------------------------------------------------------------------------------------
# values the documentation allows
# ---------------------------------------------------------------------------------------------
def test_a_huge_lambda_gives_the_zero_image_not_an_error(tmp_path, capsys):
    scene = _scene(tmp_path, SMALL.replace('methods = ["rd"]', 'methods = ["rd", "iadmm"]\nlam = 1e6'))
    code, out, err = _run(capsys, "run", str(scene), "--out", str(tmp_path / "out"), "--quiet")
    assert code == 0, err
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["methods"]["iadmm"]["iterations"] == 0


def test_a_target_far_larger_than_the_window_warns_and_scores_nan(tmp_path, capsys):
    """A 300 mm CubeSat drawn in millimetres and loaded without target.scale: 300 m across."""
    import trimesh

    trimesh.creation.box(extents=(100.0, 100.0, 300.0)).export(tmp_path / "cubesat.stl")
    scene = _mesh_scene(tmp_path, "cubesat.stl")
    code, out, err = _run(capsys, "run", str(scene), "--out", str(tmp_path / "out"))
    assert code == 0, err
    assert "target.scale" in out + err
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert any("target.scale" in w for w in report["warnings"])


def test_nan_in_an_unobserved_pulse_is_ignored():
    import clisar

    rng = np.random.default_rng(0)
    data = (rng.standard_normal((16, 24)) + 1j * rng.standard_normal((16, 24))).astype(np.complex64)
    mask = np.ones(24, bool)
    mask[5] = False
    data[:, 5] = np.nan
    r = clisar.reconstruct(data, mask, method="iadmm", engine="numpy")
    assert np.all(np.isfinite(r.image))
    data[3, 7] = np.nan  # observed: refused
    with pytest.raises(clisar.ClisarValueError, match=r"data: expected finite values .* at index \(3, 7\)"):
        clisar.reconstruct(data, mask, method="iadmm", engine="numpy")


def test_mirrored_rotations_are_refused():
    import clisar

    rot = np.tile(np.eye(3), (4, 1, 1))
    rot[2, 0, 0] = -1.0  # det -1: a mirrored body
    with pytest.raises(clisar.ClisarValueError, match=r"rotations: .*det"):
        clisar.echo_from_poses(np.zeros((1, 3)), np.ones(1), np.array([1e10, 1.01e10]),
                               np.tile([0.0, 1e6, 0.0], (4, 1)), rot, method="numpy")


def test_reconstruct_output_into_a_missing_folder(tmp_path, capsys):
    rng = np.random.default_rng(1)
    src = tmp_path / "aperture.npz"
    np.savez(src, data=(rng.standard_normal((8, 12)) + 0j).astype(np.complex64))
    code, out, err = _run(capsys, "reconstruct", str(src), "--output", str(tmp_path / "nope" / "x.npz"))
    assert code == 2 and "nope" in err and "does not exist" in err
    assert not (tmp_path / "nope").exists()


def test_the_argument_checks_word_every_refusal_alike():
    """One kit (clisar._checks) for scalar arguments: ``name: expected ..., got ...``, a wrong
    type as ClisarTypeError, a wrong value as ClisarValueError (both are ClisarError)."""
    from clisar import _checks
    from clisar.errors import ClisarTypeError, ClisarValueError

    assert _checks.finite("x", np.float32(2.5)) == 2.5 and _checks.finite("x", None, allow_none=True) is None
    assert _checks.finite("x", 0, nonnegative=True) == 0.0 and _checks.positive_int("n", np.int64(3)) == 3
    for call, error, message in [
        (lambda: _checks.finite("x", float("inf")), ClisarValueError, "x: expected a finite number, got inf"),
        (lambda: _checks.finite("x", 0, positive=True), ClisarValueError, "x: expected a finite number > 0, got 0"),
        (lambda: _checks.finite("x", -1, nonnegative=True, allow_none=True), ClisarValueError,
         "x: expected a finite number >= 0 or None, got -1"),
        (lambda: _checks.finite("x", True), ClisarTypeError, "x: expected a real number, got bool True"),
        (lambda: _checks.finite("x", "1"), ClisarTypeError, "x: expected a real number, got str '1'"),
        (lambda: _checks.positive_int("n", 0), ClisarValueError, "n: expected a positive integer, got 0"),
        (lambda: _checks.positive_int("n", 2.0), ClisarTypeError, "n: expected a positive integer, got float 2.0"),
        (lambda: _checks.choice("mode", "b", ("a",)), ClisarValueError, "mode: expected one of 'a', got 'b'"),
        (lambda: _checks.unit_rows("d", np.zeros((1, 3))), ClisarValueError, "d: row 0 is the zero vector"),
    ]:
        with pytest.raises(error) as info:
            call()
        assert str(info.value).startswith(message), (str(info.value), message)
