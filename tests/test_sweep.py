"""Parameter sweeps: the sweep file, case expansion, Dask execution, results, resume."""

import csv
import glob
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import clisar
from clisar.scene import SceneError
from clisar.sweeps import case_id, load_sweep, sweep, sweep_from_dict, sweep_to_toml, write_summary
from clisar.sweeps.runner import local_cluster_plan
from clisar.sweeps.spec import EXAMPLE

# a small, fast base scene: the built-in satellite on a turntable, 32 x 32 samples
BASE = {"target": {"orbit": "turntable"}, "radar": {"n_freqs": 32, "n_pulses": 32, "bandwidth_hz": 0.25e9},
        "imaging": {"methods": ["rd", "admm"]}}
AXES = {"aperture.missing_fraction": [0.6, 0.8], "noise.snr_db": [-10.0, 10.0]}


def spec_dict(**sweep_table):
    table = {"name": "t", "seeds": 2, "axes": AXES} | sweep_table
    return {**BASE, "sweep": table}


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _comparable(metrics: dict, drop=()) -> dict:
    """Per-method metrics with NaN as "nan" (a NaN is unequal to itself: the point targets'
    measures are NaN on an extended target), less the keys ``drop``."""
    def same(v):
        return "nan" if isinstance(v, float) and np.isnan(v) else v

    return {m: {k: same(v) for k, v in d.items() if k not in drop} for m, d in metrics.items()}


def _no_timing(metrics: dict) -> dict:
    return _comparable(metrics, ("runtime_s", "setup_s"))


# ---------------------------------------------------------------------------------------------
# the sweep file
# ---------------------------------------------------------------------------------------------
def test_product_of_axes_and_seeds_in_a_fixed_order():
    spec = sweep_from_dict(spec_dict())
    cases = spec.expand()
    assert len(spec) == len(cases) == 8
    got = [(c.params["aperture.missing_fraction"], c.params["noise.snr_db"], c.seed) for c in cases]
    assert got == [(m, s, seed) for m in (0.6, 0.8) for s in (-10.0, 10.0) for seed in (1, 2)]
    assert len({c.case_id for c in cases}) == 8
    c = cases[5]
    assert c.scene.aperture.missing_fraction == 0.8 and c.scene.noise.snr_db == -10.0 and c.scene.seed == 2
    assert c.scene.radar.n_freqs == 32 and c.scene.target.orbit == "turntable"
    assert c.case_id == case_id(c.scene)


def test_ranges_nested_tables_seed_lists_and_explicit_cases():
    spec = sweep_from_dict({**BASE, "sweep": {
        "seeds": [3, 7],
        "axes": {"noise": {"snr_db": {"start": -10, "stop": 10, "num": 3}},
                 "imaging.lam": {"start": 0.1, "stop": 0.5, "step": 0.2},
                 "radar.n_pulses": {"start": 16, "stop": 64, "num": 3, "scale": "log"}},
        "cases": [{"aperture.missing_fraction": 0.5}, {"aperture": {"missing_fraction": 0.7}}]}})
    assert spec.axes["noise.snr_db"] == [-10.0, 0.0, 10.0]
    assert spec.axes["imaging.lam"] == [0.1, 0.3, 0.5]
    assert spec.axes["radar.n_pulses"] == [16, 32, 64] and all(isinstance(v, int) for v in spec.axes["radar.n_pulses"])
    assert spec.seeds == [3, 7]
    cases = spec.expand()
    assert len(cases) == 2 * 3 * 3 * 3 * 2
    assert spec.varied_keys == ["aperture.missing_fraction", "noise.snr_db", "imaging.lam", "radar.n_pulses"]
    assert {c.scene.aperture.missing_fraction for c in cases} == {0.5, 0.7}


def test_count_of_seeds_starts_at_the_scene_seed():
    spec = sweep_from_dict({**BASE, "scene": {"seed": 10}, "sweep": {"seeds": 3, "axes": {"noise.snr_db": [0.0]}}})
    assert spec.seeds == [10, 11, 12]


def test_written_sweep_reads_back_to_the_same_cases(tmp_path):
    spec = sweep_from_dict(spec_dict(cases=[{"imaging.lam": 0.1}, {"imaging.lam": 0.2}], save=["images"]))
    path = tmp_path / "again.toml"
    path.write_text(sweep_to_toml(spec))
    again = load_sweep(path)
    assert [c.case_id for c in again.expand()] == [c.case_id for c in spec.expand()]
    assert again.save == ["metrics", "images"]


def test_example_file_is_a_valid_sweep(tmp_path):
    path = tmp_path / "example.toml"
    path.write_text(EXAMPLE)
    spec = load_sweep(path)
    assert len(spec) == 8 and spec.base.radar.n_freqs == 64


def test_base_scene_file_is_overridden_by_the_sweep_file(tmp_path):
    (tmp_path / "base.toml").write_text('[radar]\nn_freqs = 48\nn_pulses = 40\n')
    (tmp_path / "s.toml").write_text('[sweep]\nbase = "base.toml"\n[sweep.axes]\n"noise.snr_db" = [0.0]\n'
                                     '[radar]\nn_pulses = 24\n')
    spec = load_sweep(tmp_path / "s.toml")
    assert (spec.base.radar.n_freqs, spec.base.radar.n_pulses) == (48, 24)


@pytest.mark.parametrize("table, words", [
    ({"axes": {"noise.snr": [1.0]}}, ["sweep.axes", "noise.snr", "did you mean 'noise.snr_db'"]),
    ({"axes": {"seed": [1, 2]}}, ["sweep.seeds"]),
    ({"axes": {"noise": [1.0]}}, ["'noise' is a table"]),
    ({"axes": {"aperture.missing_fraction": [0.5, 1.5]}}, ["missing_fraction", "1.5", "<= 1"]),
    ({"axes": {"noise.snr_db": [1.0, 1.0]}}, ["listed twice"]),
    ({"axes": {"noise.snr_db": 3.0}}, ["expected a list of values or a range"]),
    ({"axes": {"noise.snr_db": {"start": 0, "stop": 1}}}, ["exactly one of num"]),
    ({"axes": {"noise.snr_db": {"start": 0, "stop": 1, "step": -1}}}, ["never reaches stop"]),
    ({"axes": {"radar.n_pulses": {"start": 16, "stop": 20, "num": 4}}}, ["takes integers"]),
    ({"axes": {"imaging.methods": ["rd", "omp"]}}, ["list of lists"]),
    ({"axes": {"noise.snr_db": [0.0]}, "save": ["pictures"]}, ["sweep.save", "'images'", "pictures"]),
    ({"axes": {"noise.snr_db": [0.0]}, "seeds": 0}, ["sweep.seeds", ">= 1"]),
    ({"axes": {"noise.snr_db": [0.0]}, "speed": 1}, ["sweep.speed", "unknown key"]),
    ({"axes": {"noise.snr_db": [0.0]}, "cases": [{"noise.snr_db": 1.0}]}, ["also an axis"]),
    ({"axes": {"noise.snr_db": [0.0, 0.0e0]}}, ["listed twice"]),
])
def test_bad_sweep_names_the_key(table, words):
    with pytest.raises(SceneError) as info:
        sweep_from_dict({**BASE, "sweep": table}).expand()
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_bad_base_scene_and_missing_sweep_table():
    with pytest.raises(SceneError, match=r"sweep base scene: radar.n_freqs: expected an integer"):
        sweep_from_dict({"radar": {"n_freqs": "many"}, "sweep": {"axes": {"noise.snr_db": [0.0]}}})
    with pytest.raises(SceneError, match=r"no \[sweep\] table"):
        sweep_from_dict(BASE)


def test_cases_that_are_the_same_scene_are_refused():
    with pytest.raises(SceneError, match="same scene"):
        sweep_from_dict({**BASE, "sweep": {"cases": [{"noise.snr_db": -10.0}, {"noise.model": "class_a"}]}}).expand()


def test_local_cluster_plan_follows_the_devices():
    infos = clisar.devices()
    gpus = [i for i in infos if i.type.upper() == "GPU"]
    n, pins = local_cluster_plan()
    if gpus:
        assert n == len(gpus) and len(pins) == len(gpus)
    else:
        assert (n, pins) == (min(2, os.cpu_count()), None)
    assert local_cluster_plan("cpu", 3) == (3, ["cpu"])
    with pytest.raises(clisar.ClisarValueError, match="workers"):
        local_cluster_plan(None, -1)


# ---------------------------------------------------------------------------------------------
# running: a LocalCluster with two workers on the test device
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    from clisar.sweeps.worker import WorkerSetup

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    c = Client(cluster)
    c.register_plugin(WorkerSetup(ignore_interrupt=True))
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def two_worker_run(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "dask"
    spec = sweep_from_dict(spec_dict(save=["images", "echo", "history"]))
    return spec, sweep(spec, out, client=client)


def test_two_workers_finish_every_case_into_one_table(two_worker_run):
    spec, res = two_worker_run
    assert res.ran == 8 and res.skipped == 0 and len(res.ok) == 8 and not res.failed
    rows = _read_csv(res.out / "results.csv")
    assert [r["case_id"] for r in rows] == [c.case_id for c in spec.expand()]
    for row, case in zip(rows, spec.expand()):
        assert row["status"] == "ok"
        assert float(row["aperture.missing_fraction"]) == case.params["aperture.missing_fraction"]
        assert float(row["noise.snr_db"]) == case.params["noise.snr_db"] and int(row["seed"]) == case.seed
        for m in ("rd", "admm"):
            assert np.isfinite(float(row[f"{m}.nmse_db"])) and float(row[f"{m}.runtime_s"]) > 0
            # the detection measures, and the point targets' (none isolated on the satellite: empty)
            assert 0 <= float(row[f"{m}.pd"]) <= 1 and int(row[f"{m}.false_alarms"]) >= 0
            assert row[f"{m}.false_alarms"] == str(res.records[case.case_id]["metrics"][m]["false_alarms"])
            assert all(row[f"{m}.{k}"] == "" for k in ("irw_range_m", "irw_cross_range_m", "pslr_db", "islr_db"))
        assert row["device"] and row["worker"] in ("0", "1")
        assert (res.out / row["data_file"]).is_file()
    assert {r["worker"] for r in rows} == {"0", "1"}  # both workers took cases
    saved = json.loads((res.out / "sweep.json").read_text())
    assert [c["case_id"] for c in saved["case_list"]] == [r["case_id"] for r in rows]
    assert load_sweep(res.out / "sweep.toml").expand()[3].case_id == rows[3]["case_id"]


def test_each_worker_builds_its_context_once_and_reuses_programs_and_plans(two_worker_run):
    _, res = two_worker_run
    by_worker = {}
    for case in res.cases:
        rec = res.records[case.case_id]
        by_worker.setdefault(rec["worker"], []).append(rec)
    for worker, recs in by_worker.items():
        recs.sort(key=lambda r: r["started_utc"])
        assert len({r["reuse_before"]["context_id"] for r in recs}) == 1, worker
        # the cases of a group are imaged together: the group's first case starts where the
        # worker's previous group ended, and every case of a group ends in the same state
        groups = {}
        for rec in recs:
            groups.setdefault(rec["group"], []).append(rec)
        firsts = [g[0] for g in groups.values()]
        for g in groups.values():
            assert len({json.dumps(r["reuse_after"], sort_keys=True) for r in g}) == 1, worker
            assert len(g) == g[0]["group_cases"]
        lasts = [g[-1] for g in groups.values()]
        for prev, rec in zip(lasts, firsts[1:]):  # same shapes: nothing new to build after the first group
            assert rec["reuse_before"] == prev["reuse_after"] == rec["reuse_after"], worker


def test_dask_results_equal_a_serial_run_bit_for_bit(two_worker_run, tmp_path):
    spec, res = two_worker_run
    serial = sweep(spec, tmp_path / "serial", workers=0)
    assert serial.scheduler == "in-process" and serial.ran == 8
    for case in spec.expand():
        a, b = res.records[case.case_id], serial.records[case.case_id]
        assert _no_timing(a["metrics"]) == _no_timing(b["metrics"])
        with np.load(res.out / a["data_file"]) as fa, np.load(serial.out / b["data_file"]) as fb:
            assert sorted(fa.files) == sorted(fb.files)
            for key in fa.files:
                if "wall_s" not in key:
                    np.testing.assert_array_equal(fa[key], fb[key], err_msg=key)
    # and equal to the plain pipeline on the same scene
    case = spec.expand()[6]
    direct = clisar.run(case.scene)
    with np.load(res.out / res.records[case.case_id]["data_file"]) as f:
        np.testing.assert_array_equal(f["image_admm"], direct.methods["admm"].result.image.astype(np.complex64))
        np.testing.assert_array_equal(f["echo_noisy"], direct.simulation.noisy.astype(np.complex64))
        assert json.loads(str(f["case_json"]))["case_id"] == case.case_id
    assert _no_timing(res.records[case.case_id]["metrics"]) == _no_timing(
        {n: {k: (bool(v) if isinstance(v, (bool, np.bool_)) else v) for k, v in m.metrics.items()}
         for n, m in direct.methods.items()})


def test_rerun_skips_every_finished_case(two_worker_run, client):
    spec, res = two_worker_run
    stamps = {p: os.stat(p).st_mtime_ns for p in glob.glob(str(res.out / "cases" / "*.json"))}
    again = sweep(spec, res.out, client=client)
    assert again.ran == 0 and again.skipped == 8 and len(again.ok) == 8
    assert stamps == {p: os.stat(p).st_mtime_ns for p in glob.glob(str(res.out / "cases" / "*.json"))}


def test_a_failing_case_is_recorded_and_the_rest_finish(client, tmp_path):
    broken = tmp_path / "broken.stl"
    broken.write_text("solid nothing\nthis is not a mesh\n")
    spec = sweep_from_dict({**BASE, "sweep": {"seeds": 2, "axes": {"target.model": ["builtin", str(broken)]}}})
    res = sweep(spec, tmp_path / "out", client=client)
    assert len(res.ok) == 2 and len(res.failed) == 2
    rows = _read_csv(tmp_path / "out" / "results.csv")
    assert [r["status"] for r in rows] == ["ok", "ok", "error", "error"]
    for r in rows[2:]:
        assert str(broken) in r["error"] and r["rd.nmse_db"] == ""
        rec = res.records[r["case_id"]]
        assert rec["error"]["type"] and "Traceback" in rec["error"]["traceback"]
    files = write_summary(res)
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "2 ok, 2 failed" in text and "## Failed cases" in text and "broken.stl" in text
    assert all(Path(f).is_file() for f in files)
    # a re-run retries the failed cases (they fail again) and keeps the finished ones
    again = sweep(spec, tmp_path / "out", client=client)
    assert again.ran == 2 and again.skipped == 2 and len(again.failed) == 2
    kept = sweep(spec, tmp_path / "out", workers=0, retry_failed=False)
    assert kept.ran == 0 and len(kept.failed) == 2


# ---------------------------------------------------------------------------------------------
# in process: saving, resuming after new save options, summaries
# ---------------------------------------------------------------------------------------------
def test_asking_for_more_arrays_reruns_only_cases_without_them(tmp_path):
    spec = sweep_from_dict({**BASE, "sweep": {"seeds": 2, "axes": {"noise.snr_db": [10.0]}}})
    first = sweep(spec, tmp_path / "out", workers=0)
    assert first.ran == 2 and not (tmp_path / "out" / "data").exists()
    spec.save = ["metrics", "images"]
    second = sweep(spec, tmp_path / "out", workers=0)
    assert second.ran == 2
    third = sweep(spec, tmp_path / "out", workers=0)
    assert third.ran == 0 and third.skipped == 2
    spec_more = sweep_from_dict({**BASE, "sweep": {"seeds": 3, "axes": {"noise.snr_db": [10.0]}, "save": ["images"]}})
    fourth = sweep(spec_more, tmp_path / "out", workers=0)
    assert fourth.ran == 1 and fourth.skipped == 2  # a new seed: only the new case runs


def test_without_a_folder_results_stay_in_memory():
    spec = sweep_from_dict({**BASE, "sweep": {"seeds": 1, "axes": {"noise.snr_db": [0.0, 10.0]}, "save": ["echo"]}})
    res = sweep(spec, workers=0)
    assert res.out is None and res.files == [] and len(res.ok) == 2
    arrays = res.arrays[res.cases[1].case_id]
    assert arrays["echo_clean"].shape == (32, 32) and arrays["mask"].dtype == bool
    rows = res.rows()
    assert [r["noise.snr_db"] for r in rows] == [0.0, 10.0]


def test_summary_averages_over_seeds_and_plots_each_axis(tmp_path):
    spec = sweep_from_dict(spec_dict(seeds=3, axes={"aperture.missing_fraction": [0.5, 0.8], "noise.snr_db": [10.0]}))
    res = sweep(spec, tmp_path / "out", workers=0)
    write_summary(res)
    rows = _read_csv(tmp_path / "out" / "summary.csv")
    assert len(rows) == 2 * 2  # (missing) x (rd, admm)
    for r in rows:
        members = [res.records[c.case_id]["metrics"][r["method"]]["nmse_db"] for c in res.cases
                   if c.params["aperture.missing_fraction"] == float(r["aperture.missing_fraction"])]
        assert int(r["n"]) == 3
        assert float(r["nmse_db_mean"]) == pytest.approx(np.mean(members))
        pds = [res.records[c.case_id]["metrics"][r["method"]]["pd"] for c in res.cases
               if c.params["aperture.missing_fraction"] == float(r["aperture.missing_fraction"])]
        assert float(r["pd_mean"]) == pytest.approx(np.mean(pds)) and "false_alarms_mean" in r
        assert float(r["nmse_db_std"]) == pytest.approx(np.std(members, ddof=1))
    assert (tmp_path / "out" / "plots" / "aperture.missing_fraction.png").stat().st_size > 5000
    header = next(line for line in (tmp_path / "out" / "summary.md").read_text().splitlines() if line.startswith("| aperture"))
    assert "| pd |" in header and "| false_alarms |" in header and "irw_range_m" not in header  # NaN: left out
    assert not (tmp_path / "out" / "plots" / "noise.snr_db.png").exists()  # one value: no curve


def test_a_folder_that_is_not_a_sweep_is_refused(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"noise.snr_db": [0.0]}}})
    with pytest.raises(SceneError, match="holds no sweep results"):
        sweep(spec, tmp_path, workers=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


# ---------------------------------------------------------------------------------------------
# the command line: interrupt, kill, resume
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def interruptible():
    """Ctrl-C as a terminal delivers it, also where the suite itself was started with SIGINT
    ignored (a background job of a non-interactive shell): the CLI's processes would inherit the
    ignored signal, and the sweep's latch rightly leaves an ignored SIGINT alone."""
    before = signal.getsignal(signal.SIGINT)
    if before == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "clisar.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True, **kw)


def _stop_after(proc, cases_dir: Path, n: int, sig) -> tuple[int, str]:
    """Send ``sig`` to the CLI's whole process group (as a terminal or a batch system would)
    once ``n`` case records exist; returns how many existed at that moment and what the CLI
    printed."""
    t0 = time.time()
    while len(list(cases_dir.glob("*.json"))) < n and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.01)
    done = len(list(cases_dir.glob("*.json")))
    os.killpg(proc.pid, sig)
    try:
        text, _ = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:  # never leave a process group behind: escalate, bounded
        os.killpg(proc.pid, signal.SIGKILL)
        text, _ = proc.communicate(timeout=30)
    return done, text or ""


def _stop(procs, timeout=15.0):
    """Terminate every process, then kill what has not exited within ``timeout`` seconds, and
    reap them all: a busy machine may keep a Dask worker in its shutdown for long."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=30)


def test_cli_interrupted_then_killed_then_resumed_recomputes_nothing(tmp_path, interruptible):
    (tmp_path / "s.toml").write_text(
        '[sweep]\nname = "resume"\nseeds = 40\n[sweep.axes]\n"noise.snr_db" = [-10.0, 10.0]\n'
        '[target]\norbit = "turntable"\n[radar]\nn_freqs = 32\nn_pulses = 32\nbandwidth_hz = 0.25e9\n'
        '[imaging]\nmethods = ["rd", "admm"]\n')
    total = 80  # enough cases that a busy machine cannot run them all between two polls
    out = tmp_path / "out"
    args = ("sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "1")
    proc = _cli(*args)
    done, text = _stop_after(proc, out / "cases", 2, signal.SIGINT)
    assert proc.returncode == 130 and 2 <= done < total, (proc.returncode, done, text[-3000:])
    rows = _read_csv(out / "results.csv")
    assert len(rows) == total and {r["status"] for r in rows} == {"ok", "pending"}
    proc = _cli(*args)
    killed_at, text = _stop_after(proc, out / "cases", done + 3, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL and killed_at < total, (proc.returncode, killed_at, text[-3000:])
    before = {p.name: p.read_bytes() for p in (out / "cases").glob("*.json")}
    proc = _cli(*args)
    text, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, text
    assert f"{len(before)} already finished, {total - len(before)} to run" in text
    after = {p.name: p.read_bytes() for p in (out / "cases").glob("*.json")}
    assert len(after) == total and all(after[k] == v for k, v in before.items())
    assert not list(out.glob("**/.clisar-*.tmp"))  # what a kill left half-written is cleared, never read
    rows = _read_csv(out / "results.csv")
    assert [r["status"] for r in rows] == ["ok"] * total
    assert (out / "summary.md").is_file() and (out / "plots" / "noise.snr_db.png").is_file()


def test_cli_bad_spec_is_one_clear_message(tmp_path):
    (tmp_path / "bad.toml").write_text('[sweep]\n[sweep.axes]\n"noise.snr" = [1.0]\n')
    r = subprocess.run([sys.executable, "-m", "clisar.cli", "sweep", str(tmp_path / "bad.toml"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and "noise.snr_db" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()  # nothing written for a sweep that cannot start


def test_cli_dry_run_lists_the_cases(tmp_path):
    (tmp_path / "s.toml").write_text(EXAMPLE)
    r = subprocess.run([sys.executable, "-m", "clisar.cli", "sweep", str(tmp_path / "s.toml"), "--dry-run",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 0 and "8 cases" in r.stdout and r.stdout.count("to run") == 8
    assert not (tmp_path / "o").exists()
    # the groups and the imaging plans' memory of one problem and of a group's batch, per method
    lines = r.stdout.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("imaging plans"))
    assert "groups of cases imaged together" in r.stdout and "a group of" in lines[head]
    spec = load_sweep(tmp_path / "s.toml")
    for label in spec.base.imaging.methods:
        assert any(line.split()[:1] == [label] and "(batch of" in line for line in lines[head + 1:]), lines
    r = subprocess.run([sys.executable, "-m", "clisar.cli", "sweep", str(tmp_path / "s.toml"), "--dry-run",
                        "--no-batch", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 0 and "one case per task" in r.stdout and "imaging plans" not in r.stdout


def test_workers_can_be_pinned_to_a_device(client, tmp_path):
    from clisar.sweeps.worker import WorkerSetup

    info = clisar.devices()[0]
    client.register_plugin(WorkerSetup([info.index]))  # replaces the fixture's plugin (same name)
    try:
        spec = sweep_from_dict({**BASE, "sweep": {"seeds": 2, "axes": {"noise.snr_db": [10.0]}}})
        res = sweep(spec, tmp_path / "out", client=client)
        for rec in res.records.values():
            assert rec["pinned"] == info.index and rec["device"] == info.describe()
    finally:
        client.register_plugin(WorkerSetup())


# ---------------------------------------------------------------------------------------------
# keys, paths, folders
# ---------------------------------------------------------------------------------------------
def test_scene_device_wins_over_the_workers_pin(client, tmp_path):
    from clisar.sweeps.worker import WorkerSetup

    client.register_plugin(WorkerSetup([clisar.devices()[0].index]))
    try:
        spec = sweep_from_dict({**BASE, "sweep": {"axes": {"device": ["cpu", "no-such-device"]}}})
        res = sweep(spec, tmp_path / "out", client=client)
        ok, bad = (res.records[c.case_id] for c in res.cases)
        assert ok["status"] == "ok"
        assert bad["status"] == "error" and bad["error"]["type"] == "DeviceNotFoundError"
    finally:
        client.register_plugin(WorkerSetup())


@pytest.mark.parametrize("axes, words", [
    ({"scene.radar.n_freqs": [64]}, ["scene. prefix is for name, seed and device", "'radar.n_freqs'"]),
    ({"scene.seed": [1, 2]}, ["sweep.seeds"]),
    ({"noise.snr_db": {"start": 0, "stop": 1, "nums": 3}}, ["range table takes start, stop", "nums"]),
    ({"noise.snr_db": {}}, ["range table", "empty table"]),
    ({"noise": {}}, ["'noise' is an empty table"]),
])
def test_key_spellings_and_range_tables_are_checked(axes, words):
    with pytest.raises(SceneError) as info:
        sweep_from_dict({**BASE, "sweep": {"axes": axes}})
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_nested_tables_of_value_keys_and_canonical_spellings():
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"target": {"scale": [1.0, 0.5]}, "scene.name": ["a", "b"]}}})
    assert list(spec.axes) == ["target.scale", "name"]
    assert [c.scene.target.scale for c in spec.expand()] == [1.0, 1.0, 0.5, 0.5]


def test_ranges_through_zero_land_on_zero_and_values_take_the_scene_types():
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {
        "noise.snr_db": {"start": -0.3, "stop": 0.3, "step": 0.1}, "imaging.lam": [0, 0.5]}}})
    assert spec.axes["noise.snr_db"] == [-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3]
    assert str(spec.axes["noise.snr_db"][3]) == "0.0"
    params = [c.params["imaging.lam"] for c in spec.expand()]
    assert all(isinstance(v, float) for v in params) and params[0] == 0.0


def _box(path, size=1.0):
    import trimesh

    trimesh.creation.box(extents=(size, 2 * size, 3 * size)).export(path)


def test_mesh_paths_are_relative_to_the_sweep_file_and_ids_follow_the_content(tmp_path, monkeypatch):
    (tmp_path / "meshes").mkdir()
    _box(tmp_path / "meshes" / "box.stl")
    (tmp_path / "s.toml").write_text('[sweep]\n[sweep.axes]\n"target.model" = ["builtin", "meshes/box.stl"]\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    a = load_sweep(tmp_path / "s.toml").expand()
    assert a[1].scene.target.model == str((tmp_path / "meshes" / "box.stl").resolve())
    monkeypatch.chdir(tmp_path)
    b = load_sweep("s.toml").expand()
    c = load_sweep(tmp_path / ".." / tmp_path.name / "s.toml").expand()
    assert [x.case_id for x in a] == [x.case_id for x in b] == [x.case_id for x in c]
    _box(tmp_path / "meshes" / "box.stl", size=2.0)  # the same file name, another body
    d = load_sweep("s.toml").expand()
    assert d[0].case_id == a[0].case_id and d[1].case_id != a[1].case_id


def test_another_sweep_into_the_same_folder_needs_force_and_keeps_the_old_spec(tmp_path):
    one = sweep_from_dict({**BASE, "sweep": {"name": "one", "axes": {"noise.snr_db": [10.0]}}})
    two = sweep_from_dict({**BASE, "sweep": {"name": "two", "axes": {"noise.snr_db": [10.0, 0.0]}}})
    sweep(one, tmp_path / "out", workers=0)
    with pytest.raises(SceneError, match="holds the sweep named 'one', not 'two'.*--force"):
        sweep(two, tmp_path / "out", workers=0)
    res = sweep(two, tmp_path / "out", workers=0, force=True)
    assert res.skipped == 1 and res.ran == 1  # the same scene is the same case, whatever the sweep's name
    (old,) = (tmp_path / "out" / "history").glob("*-sweep.toml")
    assert 'name = "one"' in old.read_text() and 'name = "two"' in (tmp_path / "out" / "sweep.toml").read_text()
    more = sweep_from_dict({**BASE, "sweep": {"name": "two", "seeds": 2, "axes": {"noise.snr_db": [10.0, 0.0]}}})
    assert sweep(more, tmp_path / "out", workers=0).ran == 2  # the same sweep, extended: no force needed


def test_a_folder_in_use_is_refused_and_crash_leftovers_are_cleared(tmp_path):
    from clisar.sweeps.store import SweepStore

    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"noise.snr_db": [10.0]}}})
    cases = spec.expand()
    first = SweepStore(tmp_path / "out")
    first.open(spec, cases)
    try:
        with pytest.raises(SceneError, match="in use by another running sweep"):
            sweep(spec, tmp_path / "out", workers=0)
    finally:
        first.close()
    (tmp_path / "out" / "cases" / ".clisar-half.tmp").write_text("{")
    assert sweep(spec, tmp_path / "out", workers=0).ran == 1
    assert not list((tmp_path / "out").glob("**/.clisar-*.tmp"))


@pytest.mark.parametrize("args, words", [
    (["--scheduler", "nonsense"], ["scheduler", "nonsense"]),
    (["--workers", "-1"], ["workers", "-1"]),
    (["--device", "no-such-device"], ["no-such-device"]),
])
def test_cli_bad_cluster_options_write_nothing(tmp_path, args, words):
    (tmp_path / "s.toml").write_text(EXAMPLE)
    r = subprocess.run([sys.executable, "-m", "clisar.cli", "sweep", str(tmp_path / "s.toml"), "--out",
                        str(tmp_path / "o"), *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    for w in words:
        assert w in r.stderr
    assert not (tmp_path / "o").exists()


def test_cli_runs_unchanged_on_a_running_dask_cluster(tmp_path):
    """A scheduler and a worker started with Dask's own command line, as on a cluster."""
    dask = str(Path(sys.executable).with_name("dask"))
    info = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--port", "0", "--dashboard-address", ":0", "--scheduler-file",
                               str(info)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen([dask, "worker", "--scheduler-file", str(info), "--nthreads", "1", "--name", "0",
                                       "--no-nanny"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        t0 = time.time()
        while not info.exists() and time.time() - t0 < 60:
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        (tmp_path / "s.toml").write_text(
            '[sweep]\nseeds = 2\n[sweep.axes]\n"noise.snr_db" = [10.0]\n[target]\norbit = "turntable"\n'
            '[radar]\nn_freqs = 32\nn_pulses = 32\nbandwidth_hz = 0.25e9\n[imaging]\nmethods = ["rd"]\n')
        r = subprocess.run([sys.executable, "-m", "clisar.cli", "sweep", str(tmp_path / "s.toml"), "--out",
                            str(tmp_path / "out"), "--scheduler", address], capture_output=True, text=True, timeout=180)
        assert r.returncode == 0, r.stdout + r.stderr
        assert f"({address}, 1 worker)" in r.stderr
        rows = _read_csv(tmp_path / "out" / "results.csv")
        assert [row["status"] for row in rows] == ["ok", "ok"] and {row["worker"] for row in rows} == {"0"}
    finally:
        _stop(procs[::-1])  # the worker first, so it does not wait for a scheduler that is gone


# ---------------------------------------------------------------------------------------------
# re-runs never lose what was saved; odd values
# ---------------------------------------------------------------------------------------------
def test_other_arrays_are_added_to_the_saved_ones(tmp_path):
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"noise.snr_db": [10.0]}, "save": ["images"]}})
    sweep(spec, tmp_path / "out", workers=0)
    spec.save = ["metrics", "echo"]
    res = sweep(spec, tmp_path / "out", workers=0)
    rec = res.records[res.cases[0].case_id]
    assert rec["saved"] == ["metrics", "images", "echo"]
    with np.load(tmp_path / "out" / rec["data_file"]) as f:
        assert "image_admm" in f.files and "echo_noisy" in f.files
    spec.save = ["metrics", "images"]
    assert sweep(spec, tmp_path / "out", workers=0).ran == 0


def test_a_failed_rerun_keeps_the_finished_record(tmp_path, monkeypatch):
    from clisar.sweeps import worker

    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"noise.snr_db": [10.0]}}})
    first = sweep(spec, tmp_path / "out", workers=0)
    cid = first.cases[0].case_id

    def broken(result, save):
        raise MemoryError("device out of memory")

    monkeypatch.setattr(worker, "_arrays", broken)
    spec.save = ["metrics", "images"]
    res = sweep(spec, tmp_path / "out", workers=0)
    rec = res.records[cid]
    assert rec["status"] == "ok" and rec["rerun_error"]["type"] == "MemoryError"
    assert _comparable(rec["metrics"]) == _comparable(first.records[cid]["metrics"])
    monkeypatch.undo()
    assert sweep(spec, tmp_path / "out", workers=0).ran == 1  # still lacks the images: retried


def test_the_folder_is_released_when_writing_fails(tmp_path, monkeypatch):
    from clisar.sweeps.store import SweepStore

    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"noise.snr_db": [10.0]}}})

    def full_disk(self, *args):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(SweepStore, "write_table", full_disk)
        with pytest.raises(OSError, match="No space left"):
            sweep(spec, tmp_path / "out", workers=0)
    assert sweep(spec, tmp_path / "out", workers=0).skipped == 1  # not "in use": the lock was released


def test_exact_reconstructions_give_infinite_nmse_in_strict_json(tmp_path):
    spec = sweep_from_dict({**BASE, "sweep": {"seeds": 2, "axes": {"noise.model": ["none"]}},
                            "aperture": {"pattern": "none"}})
    res = sweep(spec, tmp_path / "out", workers=0, summary=True)
    for case in res.cases:
        text = (tmp_path / "out" / "cases" / f"{case.case_id}.json").read_text()
        json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    rows = {r["method"]: r for r in _read_csv(tmp_path / "out" / "summary.csv")}
    # admm on the full noise-free aperture reproduces its reference exactly: NMSE -inf dB, counted
    assert int(rows["admm"]["n"]) == 2 and float(rows["admm"]["nmse_db_mean"]) == -np.inf
    again = sweep(spec, tmp_path / "out", workers=0)  # records read back from disk: floats again
    assert again.skipped == 2 and again.records[res.cases[0].case_id]["metrics"]["admm"]["nmse_db"] == -np.inf
    assert all(r["status"] == "ok" for r in res.rows())


def test_summary_needs_a_folder_and_handles_list_and_string_axes(tmp_path):
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"imaging.methods": [["rd"], ["admm"]],
                                                       "noise.model": ["awgn", "class_a"]}}})
    with pytest.raises(clisar.ClisarValueError, match="out="):
        write_summary(sweep(spec, workers=0))
    res = sweep(spec, tmp_path / "out", workers=0, summary=True)
    assert (tmp_path / "out" / "plots" / "imaging.methods.png").is_file()
    assert (tmp_path / "out" / "plots" / "noise.model.png").is_file()
    assert {r["method"] for r in _read_csv(tmp_path / "out" / "summary.csv")} == {"rd", "admm"}
    assert len(res.ok) == 4


def test_log_ranges_keep_every_decade_and_the_scene_table_spelling():
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {
        "imaging.lam": {"start": 1e-13, "stop": 10.0, "num": 15, "scale": "log"}, "scene": {"device": ["", "cpu"]}}}})
    assert spec.axes["imaging.lam"][:3] == [1e-13, 1e-12, 1e-11] and spec.axes["imaging.lam"][-1] == 10.0
    assert spec.axes["device"] == ["", "cpu"]


def test_methods_are_those_the_cases_run():
    one = sweep_from_dict({**BASE, "sweep": {"axes": {"imaging.methods": [["rd"], ["iadmm", "rd"]]}}})
    assert one.methods == ["rd", "iadmm"]
    two = sweep_from_dict({**BASE, "sweep": {"cases": [{"imaging.methods": ["omp"]}, {"noise.snr_db": 0.0}]}})
    assert two.methods == ["rd", "admm", "omp"]


def test_workers_get_mesh_bytes_and_need_no_shared_files(client, tmp_path):
    from clisar.scene import scene_to_dict
    from clisar.sweeps.worker import run_case

    _box(tmp_path / "box.stl")
    spec = sweep_from_dict({**BASE, "target": {"orbit": "turntable", "model": str(tmp_path / "box.stl")},
                            "sweep": {"seeds": 2, "axes": {"noise.snr_db": [10.0]}}})
    res = sweep(spec, tmp_path / "out", client=client)
    assert len(res.ok) == 2
    rec = res.records[res.cases[0].case_id]
    import hashlib

    assert rec["files_sha256"]["target.model"] == hashlib.sha256((tmp_path / "box.stl").read_bytes()).hexdigest()
    direct = clisar.run(res.cases[0].scene)
    assert _no_timing(rec["metrics"]) == _no_timing({n: m.metrics for n, m in direct.methods.items()})
    # a worker on a machine without the file: only the bytes travel
    task = {"case_id": "x", "index": 0, "save": ["metrics"], "device": None,
            "scene": scene_to_dict(res.cases[0].scene) | {"target": {**scene_to_dict(res.cases[0].scene)["target"],
                                                                    "model": "/nowhere/box.stl"}},
            "files": {"target.model": {"name": "box.stl", "data": (tmp_path / "box.stl").read_bytes()}}}
    record, _ = run_case(task)
    assert record["status"] == "ok", record.get("error")
    assert _no_timing(record["metrics"]) == _no_timing(rec["metrics"])


def test_a_truncated_data_file_is_recomputed(tmp_path):
    """A reused case's arrays are checked against the size and hash its record stored."""
    spec = sweep_from_dict({**BASE, "sweep": {"axes": {"noise.snr_db": [10.0]}, "save": ["images"]}})
    first = sweep(spec, tmp_path / "out", workers=0)
    rec = first.records[first.cases[0].case_id]
    data = tmp_path / "out" / rec["data_file"]
    assert rec["data_bytes"] == data.stat().st_size and len(rec["data_sha256"]) == 64
    assert sweep(spec, tmp_path / "out", workers=0).ran == 0
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    again = sweep(spec, tmp_path / "out", workers=0)
    assert again.ran == 1
    with np.load(data) as f:
        assert "image_admm" in f.files
    new = again.records[first.cases[0].case_id]["metrics"]
    assert {m: v["nmse_db"] for m, v in new.items()} == {m: v["nmse_db"] for m, v in rec["metrics"].items()}


def test_a_local_cluster_listens_on_this_machine_only():
    """Scheduler, workers and the dashboard / metrics server of a default sweep cluster bind to
    127.0.0.1 (Dask's HTTP server would otherwise listen on every interface)."""
    from distributed import Client

    from clisar.sweeps import runner

    with runner._executor(["x"], None, 1, None, None) as (_, where):
        assert where["scheduler"].startswith("tcp://127.0.0.1:")
        client = Client(where["scheduler"], timeout="20s")
        try:
            info = client.scheduler_info()
            assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
            http = client.run_on_scheduler(lambda dask_scheduler: [
                sock.getsockname()[0] for server in [dask_scheduler.http_server] for sock in server._sockets.values()])
            assert http and all(host == "127.0.0.1" for host in http), http
        finally:
            client.close()


def test_a_ctrl_c_that_something_swallowed_still_stops_the_sweep(interruptible):
    """Python drops an exception raised in a destructor: a Ctrl-C landing there would be lost.
    The sweep's latch remembers the signal and raises again after the next finished case, and
    puts the previous handler back."""
    from clisar.sweeps.runner import _InterruptLatch

    before = signal.getsignal(signal.SIGINT)
    with _InterruptLatch() as latch:
        latch.check()  # nothing pressed: no effect
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            pass  # swallowed, as in a destructor
        with pytest.raises(KeyboardInterrupt):
            latch.check()
    assert signal.getsignal(signal.SIGINT) is before


# ---------------------------------------------------------------------------------------------
# groups of cases (batch_cases): imaged together, the same results as one case per task
# ---------------------------------------------------------------------------------------------
def _assert_same_results(a, b, out_a=None, out_b=None):
    """Two sweeps of the same cases: equal status, metrics (times aside), errors and arrays."""
    assert a.records.keys() == b.records.keys()
    for cid, ra in a.records.items():
        rb = b.records[cid]
        assert ra["status"] == rb["status"], cid
        if ra["status"] != "ok":
            assert ra["error"]["type"] == rb["error"]["type"] and ra["error"]["message"] == rb["error"]["message"]
            continue
        assert _no_timing(ra["metrics"]) == _no_timing(rb["metrics"]), cid
        assert ra["warnings"] == rb["warnings"]
        if out_a is None or "data_file" not in ra:
            continue
        with np.load(out_a / ra["data_file"]) as fa, np.load(out_b / rb["data_file"]) as fb:
            assert sorted(fa.files) == sorted(fb.files)
            for key in fa.files:
                if "wall_s" in key or key == "case_json":
                    continue
                np.testing.assert_array_equal(fa[key], fb[key], err_msg=key)


def test_grouped_cases_equal_one_case_per_task_in_process(tmp_path):
    spec = sweep_from_dict({**BASE, "imaging": {"methods": ["rd", "omp", "admm", "iadmm_lad"]},
                            "sweep": {"seeds": 3, "axes": {"noise.snr_db": [0.0, 10.0]},
                                      "save": ["images", "echo", "history"]}})
    single = sweep(spec, tmp_path / "single", workers=0, batch_cases=False)
    grouped = sweep(spec, tmp_path / "grouped", workers=0)
    assert {r["group_cases"] for r in single.records.values()} == {1}
    assert {r["group_cases"] for r in grouped.records.values()} == {6}
    assert len({r["group"] for r in grouped.records.values()}) == 1
    _assert_same_results(grouped, single, tmp_path / "grouped", tmp_path / "single")
    # the table is the same too (the times aside)
    rows_a, rows_b = _read_csv(tmp_path / "grouped" / "results.csv"), _read_csv(tmp_path / "single" / "results.csv")
    drop = ("worker", "pid", "started_utc", "finished_utc", "case_s", "data_file")
    for ra, rb in zip(rows_a, rows_b):
        assert {k: v for k, v in ra.items() if not k.endswith(("_s", *drop))} == \
               {k: v for k, v in rb.items() if not k.endswith(("_s", *drop))}


def test_grouped_dask_run_equals_one_case_per_task(two_worker_run, tmp_path):
    spec, res = two_worker_run
    assert max(r["group_cases"] for r in res.records.values()) > 1  # the fixture's run was grouped
    single = sweep(spec, tmp_path / "single", workers=0, batch_cases=False)
    _assert_same_results(res, single, res.out, tmp_path / "single")


def test_groups_are_bounded_and_split(tmp_path):
    from clisar.pipeline import imaging_plan_bytes
    from clisar.sweeps.runner import case_groups

    spec = sweep_from_dict({**BASE, "sweep": {"seeds": 40, "axes": {"radar.n_pulses": [32, 16]}}})
    cases = spec.expand()
    groups = case_groups(cases, 1)
    assert sorted(i for g in groups for i in g) == list(range(len(cases)))
    assert [len(g) for g in groups] == [16, 16, 8, 16, 16, 8]  # at most 16, one shape a group
    for g in groups:
        assert len({cases[i].scene.radar.n_pulses for i in g}) == 1
    assert max(len(g) for g in case_groups(cases, 2)) == 10  # two workers: two groups each, or more
    three = sum(b for _, b in imaging_plan_bytes(cases[0].scene, 3).values())  # every method's batch of 3
    assert three < sum(b for _, b in imaging_plan_bytes(cases[0].scene, 4).values())
    small = case_groups(cases, 1, memory_bytes=three)
    assert sorted(i for g in small for i in g) == list(range(len(cases)))
    assert max(len(g) for g in small if cases[g[0]].scene.radar.n_pulses == 32) == 3
    for g in small:  # each group's batch within the budget, and one more case would not be
        sizes = [sum(b for _, b in imaging_plan_bytes(cases[g[0]].scene, k).values()) for k in (len(g), len(g) + 1)]
        assert sizes[0] <= three < sizes[1] or len(g) < 3
    assert all(len(g) == 1 for g in case_groups(cases, 1, memory_bytes=1))  # never refused: alone


def test_a_case_that_fails_in_a_group_fails_alone(tmp_path, monkeypatch):
    broken = tmp_path / "broken.stl"
    broken.write_text("solid nothing\nthis is not a mesh\n")
    spec = sweep_from_dict({**BASE, "sweep": {"seeds": 3, "axes": {"target.model": ["builtin", str(broken)]}}})
    single = sweep(spec, tmp_path / "single", workers=0, batch_cases=False)
    grouped = sweep(spec, tmp_path / "grouped", workers=0)
    assert len(grouped.ok) == 3 and len(grouped.failed) == 3
    assert max(r["group_cases"] for r in grouped.records.values()) == 6
    _assert_same_results(grouped, single)
    for case in grouped.failed:
        assert str(broken) in grouped.records[case.case_id]["error"]["message"]
    # a case whose imaging fails: the batch raises, each case is imaged alone, and that case fails
    from clisar import pipeline

    image_many = pipeline.image_many

    def failing(sims, *a, **kw):
        raise RuntimeError("the batch failed")

    def image_or_fail(sim, *a, **kw):
        if sim.scene.seed == 2:
            raise RuntimeError("seed 2 cannot be imaged")
        return image_many([sim], *a, **kw)[0]

    monkeypatch.setattr(pipeline, "image_many", failing)
    monkeypatch.setattr(pipeline, "image", image_or_fail)
    res = sweep(spec, tmp_path / "faulty", workers=0)
    bad = [c for c in res.failed if c.params["target.model"] == "builtin"]
    assert [c.seed for c in bad] == [2] and res.records[bad[0].case_id]["error"]["message"] == "seed 2 cannot be imaged"
    for case in res.ok:
        assert _no_timing(res.records[case.case_id]["metrics"]) == _no_timing(single.records[case.case_id]["metrics"])
    assert len(res.ok) == 2


def test_cli_no_batch_runs_one_case_per_task(tmp_path):
    spec = {**BASE, "sweep": {"name": "nb", "seeds": 2}}
    (tmp_path / "s.toml").write_text(sweep_to_toml(sweep_from_dict(spec)))
    r = subprocess.run([sys.executable, "-m", "clisar.cli", "sweep", str(tmp_path / "s.toml"), "--workers", "0",
                        "--no-batch", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(p.read_text()) for p in (tmp_path / "o" / "cases").glob("*.json")]
    assert len(recs) == 2 and {r["group_cases"] for r in recs} == {1}
