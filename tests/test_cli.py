"""Command-line conventions: shared options anywhere, negative values, exit codes, streams, the
reconstruct command on a run's own outputs, device selection from the environment."""

import os

import numpy as np
import pytest

from clisar import cli
from clisar.device import devices, find_device

SMALL = ('[target]\norbit = "turntable"\n[radar]\nn_freqs = 32\nn_pulses = 32\nbandwidth_hz = 0.25e9\n'
         '[imaging]\nmethods = ["rd", "omp"]\n')


def _run(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("argv", [["-q", "--device", "cpu", "run", "s.toml"], ["run", "s.toml", "-q", "--device", "cpu"],
                                  ["-q", "run", "--device", "cpu", "s.toml"]])
def test_shared_options_before_or_after_the_command(argv):
    args = cli.build_parser().parse_args(argv)
    assert args.quiet is True and args.device == "cpu" and args.scene == "s.toml" and args.debug is False


def test_output_folders_take_the_short_option():
    parse = cli.build_parser().parse_args
    assert parse(["demo", "-o", "x"]).out == "x" and parse(["run", "s.toml", "-o", "y"]).out == "y"
    assert parse(["sweep", "s.toml", "-o", "z"]).out == "z"
    assert parse(["reconstruct", "data.npz", "-o", "img.npz"]).output == "img.npz"


def test_an_option_after_the_command_does_not_reset_one_before():
    args = cli.build_parser().parse_args(["--seed", "7", "-v", "demo", "--out", "x"])
    assert args.seed == 7 and args.verbose is True and args.quiet is False


def test_negative_coordinates_in_site(capsys):
    code, out, err = _run(capsys, "passes", "--site", "-33.9,18.4,10", "--start", "2025-01-28T00:00Z", "--hours", "6")
    assert code == 0, err
    assert "-33.9" in out


def test_debug_shows_the_traceback(tmp_path, capsys):
    from clisar.errors import ClisarError

    bad = tmp_path / "s.toml"
    bad.write_text("[radar]\nn_freqs = 1\n")
    code, _, err = _run(capsys, "run", str(bad), "--out", str(tmp_path / "o"))
    assert code == 2 and err.startswith("clisar: error: radar.n_freqs")
    with pytest.raises(ClisarError, match="radar.n_freqs"):
        cli.main(["--debug", "run", str(bad), "--out", str(tmp_path / "o")])


def test_echo_check_exits_1_above_its_bound(capsys, monkeypatch, device):
    argv = ["echo-check", "--pulses", "8", "--freqs", "16", "--scatterers", "32", "--device", device.info.index]
    code, out, err = _run(capsys, *argv)
    assert code == 0 and "ABOVE" not in out
    import clisar.echo

    monkeypatch.setattr(clisar.echo, "ACCURACY_BOUNDS", {"single": 1e-30, "double": 1e-30})
    code, out, err = _run(capsys, *argv)
    assert code == 1 and "ABOVE THE BOUND" in out and "above their accuracy bound" in err


def test_run_progress_goes_to_stderr_and_results_to_stdout(tmp_path, capsys, device):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL)
    code, out, err = _run(capsys, "run", str(scene), "--out", str(tmp_path / "o"), "--device", device.info.index)
    assert code == 0, err
    assert "] echo ..." in err and "] imaging omp ..." in err and "clisar 0." in err
    assert "] echo" not in out and "method" in out and "wrote" in out


def test_reconstruct_reads_the_runs_own_data_files(tmp_path, capsys, device):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL)
    assert cli.main(["run", str(scene), "--out", str(tmp_path / "o"), "--device", device.info.index, "-q"]) == 0
    images = []
    for name in ("data.npz", "data.mat"):
        code, out, err = _run(capsys, "reconstruct", str(tmp_path / "o" / name), "--method", "omp",
                              "--output", str(tmp_path / f"{name}.omp.npz"), "--device", device.info.index)
        assert code == 0, err
        assert "NMSE" in out  # the run's truth map came along
        with np.load(tmp_path / f"{name}.omp.npz") as f:
            assert str(f["axis_unit"]) == "m"  # and its axes in metres
            images.append(f["image"])
    np.testing.assert_allclose(images[0], images[1], rtol=0, atol=1e-6 * np.abs(images[0]).max())


def test_reconstruct_names_what_is_missing(tmp_path, capsys):
    src = tmp_path / "x.npz"
    np.savez(src, echo=np.ones((4, 4), complex))
    code, _, err = _run(capsys, "reconstruct", str(src))
    assert code == 2 and "holds no array named 'echo_noisy' or 'data'" in err and "['echo']" in err
    code, _, err = _run(capsys, "reconstruct", str(tmp_path / "missing.npz"))
    assert code == 2 and "is not a file" in err


def test_device_indices_are_pyopencls():
    import pyopencl as cl

    expected = [f"{p}:{d}" for p, plat in enumerate(cl.get_platforms()) for d, _ in enumerate(plat.get_devices())]
    assert [i.index for i in devices()] == expected
    for info, (p, plat) in zip(devices(), [(p, plat) for p, plat in enumerate(cl.get_platforms()) for _ in plat.get_devices()]):
        assert info.platform == plat.name.strip()


def test_pyopencl_ctx_is_the_fallback_selection(monkeypatch):
    monkeypatch.delenv("CLISAR_DEVICE", raising=False)
    first = devices()[0]
    monkeypatch.setenv("PYOPENCL_CTX", first.index.split(":")[0])
    assert find_device().index == first.index
    monkeypatch.setenv("PYOPENCL_CTX", first.index)
    assert find_device().index == first.index
    monkeypatch.setenv("CLISAR_DEVICE", first.index)  # clisar's own variable comes first
    monkeypatch.setenv("PYOPENCL_CTX", "99:0")
    assert find_device().index == first.index
    monkeypatch.delenv("CLISAR_DEVICE")
    with pytest.raises(Exception, match="99:0"):
        find_device()
    assert os.environ["PYOPENCL_CTX"] == "99:0"


def _table_row(out: str, name: str) -> dict:
    """The row ``name`` of a printed results table, by its header's labels."""
    lines = out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("method") and "NMSE vs truth dB" in line)
    labels = [label for _, label, _, _ in cli.TABLE_COLUMNS]
    row = next(line for line in lines[head + 1:] if line.split()[:1] == [name]).split()[1:]
    return {label: (float("nan") if cell == "–" else float(cell)) for label, cell in zip(labels, row)}


def test_reconstruct_scores_as_the_report_and_composes_with_force(tmp_path, capsys, device):
    """`clisar reconstruct RUN/data.npz --method iadmm --loss lad` prints the report's measures
    of its iadmm_lad row (gain-corrected, against the truth map and the full-aperture image),
    writes beside the run's folder under a name with method and loss, and a later --force run
    of the same folder still succeeds."""
    import json

    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace('methods = ["rd", "omp"]', 'methods = ["rd", "iadmm_lad"]'))
    run = tmp_path / "o"
    dev = device.info.index
    assert cli.main(["run", str(scene), "--out", str(run), "--device", dev, "-q"]) == 0
    capsys.readouterr()
    report = json.loads((run / "report.json").read_text())["methods"]["iadmm_lad"]
    code, out, err = _run(capsys, "reconstruct", str(run / "data.npz"), "--method", "iadmm", "--loss", "lad",
                          "--device", dev)
    assert code == 0, err
    row = _table_row(out, "iadmm_lad")
    assert abs(row["NMSE vs truth dB"] - report["nmse_truth_db"]) <= 0.05
    assert abs(row["NMSE dB"] - report["nmse_db"]) <= 0.05
    assert abs(row["entropy"] - report["entropy"]) <= 0.01 and row["iterations"] == report["iterations"]
    written = tmp_path / "o.iadmm_lad.npz"
    assert f"wrote {written}" in out and written.is_file()
    # nothing in the run's folder but what its manifest lists (and the manifest)
    assert {p.name for p in run.iterdir()} - {"clisar-outputs.json"} == {
        f["name"] for f in json.loads((run / "clisar-outputs.json").read_text())["files"]}
    with np.load(written) as f:
        assert json.loads(str(f["metrics"]))["nmse_truth_db"] == pytest.approx(row["NMSE vs truth dB"], abs=0.005)
    code, out, err = _run(capsys, "run", str(scene), "--out", str(run), "--device", dev, "--force", "-q")
    assert code == 0, err
    # a plain file: beside it, the loss in the name; l2 keeps the method's name alone
    with np.load(run / "data.npz") as f:
        np.savez(tmp_path / "mine.npz", data=f["echo_noisy"], mask=f["mask"])
    for loss, name in (("l2", "mine.iadmm.npz"), ("huber", "mine.iadmm_huber.npz")):
        code, out, err = _run(capsys, "reconstruct", str(tmp_path / "mine.npz"), "--loss", loss, "--device", dev)
        assert code == 0 and (tmp_path / name).is_file(), err
        assert _table_row(out, name[5:-4])["NMSE vs truth dB"] != _table_row(out, name[5:-4])["NMSE vs truth dB"]  # NaN


def test_quiet_keeps_results_and_warnings(tmp_path, capsys, device):
    """-q drops the progress lines only: the table and the written-files line stay on stdout,
    warnings on stderr."""
    scene = tmp_path / "s.toml"
    # a CPI long enough that scatterers migrate through range cells under range-Doppler imaging
    scene.write_text(SMALL.replace("[imaging]\n", '[imaging]\nformation = "rd"\n')
                     .replace('orbit = "turntable"', 'orbit = "turntable"\nturntable_rate_deg_s = 20.0')
                     .replace("bandwidth_hz = 0.25e9", "bandwidth_hz = 2e9"))
    code, out, err = _run(capsys, "-q", "run", str(scene), "--out", str(tmp_path / "o"), "--device", device.info.index)
    assert code == 0, err
    assert "NMSE vs truth dB" in out and _table_row(out, "omp") and f"to {tmp_path / 'o'}/" in out
    assert "warning: scatterers migrate" in err
    assert "] echo ..." not in err and "clisar 0." not in err
