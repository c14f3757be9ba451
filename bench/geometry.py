"""Observation-geometry benchmark: per-pulse poses and look angles / pass search, with the error
of each timed output next to its time.

    python bench/geometry.py [--repeats R] [--pulses 4096]

Cases (all on the host in NumPy float64 + python-sgp4; no OpenCL kernel is involved, the device
only names the machine):

* ``cpi_poses`` for N pulses of the default scene (ISS over the default site, centred on the
  2025-01-28 11:40 UTC culmination), for each attitude model; error: the largest difference of
  the pose range |los| from ``Site.observe`` (an independent ITRS path), and from skyfield's
  topocentric distance when skyfield is installed.
* ``turntable_poses`` for N pulses; error: largest |exact range − closed form − far-field term|.
* ``Site.observe`` on a 7-day grid at 10 s; error: largest elevation difference from skyfield.
* ``find_passes`` over 7 days at a 10° mask (size: number of events); error: largest difference
  of rise, culmination and set times from skyfield's ``find_events`` (limited by skyfield's own
  event precision), and skyfield's elevation at our rise and set times minus the mask.

Times are the minimum and median of the repeats after one warm-up call. The machine is shared
with other jobs, so timings are noisy.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.data import DEFAULT_SITE, ISS_TLE  # noqa: E402
from clisar.geometry import Attitude, cpi_poses, turntable_poses, turntable_ranges_m  # noqa: E402
from clisar.orbit import EarthOrientation, EpochWarning, Satellite, Site, find_passes  # noqa: E402

FREQS = 9.5e9 + 1.0e9 * np.arange(256) / 256
CULMINATION = "2025-01-28T11:40:02Z"
WEEK = ("2025-01-26T06:00Z", "2025-02-02T06:00Z")


def _skyfield():
    try:
        from skyfield.api import EarthSatellite, load, wgs84
    except ImportError:
        return None
    ts = load.timescale()
    lines = ISS_TLE.splitlines()
    return ts, EarthSatellite(lines[1], lines[2], lines[0], ts), wgs84.latlon(*DEFAULT_SITE[:2], elevation_m=DEFAULT_SITE[2])


def _sf_times(ts, times):
    return ts.from_datetimes([t.astype("datetime64[us]").item().replace(tzinfo=dt.timezone.utc) for t in times])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None, help="only names the machine in the result files")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pulses", type=int, default=4096)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", EpochWarning)  # a 7-day window reaches past warn_epoch_days by design
    dev = clisar.get_device(args.device)
    sat = Satellite.from_tle(ISS_TLE)
    site = Site(*DEFAULT_SITE, min_elevation_deg=10.0)
    sf = _skyfield()
    n = args.pulses
    rows = []

    def add(case, size, fn, err_fn, err_name):
        first, tmin, tmed, out = _common.timed(fn, args.repeats)
        err = err_fn(out)
        rows.append(dict(case=case, size=size, first_s=first, min_s=tmin, median_s=tmed, error=err, error_kind=err_name))
        print(f"{case:<34}{size:>9}{tmin * 1e3:>11.2f}{tmed * 1e3:>11.2f}   {err:.3g} ({err_name})", flush=True)

    print(f"device (names the machine only): {dev.info.describe()}; skyfield: {'yes' if sf else 'no'}")
    print(f"{'case':<34}{'size':>9}{'min ms':>11}{'median ms':>11}   error")
    prf = 2000.0  # 4096 pulses = 2 s around culmination
    for label, att in (("lvlh", "lvlh"), ("inertial", "inertial"), ("spin 0.05 rad/s", Attitude.spin(0.05, (0.2, 0.1, 1.0)))):
        def poses(att=att):
            return cpi_poses(sat, site, FREQS, prf_hz=prf, n_pulses=n, center_utc=CULMINATION, attitude=att)

        def err_observe(g):
            return float(np.max(np.abs(g.ref_range_m - site.observe(sat, g.times_utc).range_m)))

        add(f"cpi_poses {label}", n, poses, err_observe, "m, range norm(los) vs Site.observe")
    if sf:
        ts, es, top = sf
        g = cpi_poses(sat, site, FREQS, prf_hz=prf, n_pulses=n, center_utc=CULMINATION)
        t = _sf_times(ts, g.times_utc)
        geo_sf = cpi_poses(sat, site, FREQS, prf_hz=prf, n_pulses=n, center_utc=CULMINATION,
                           eop=EarthOrientation(ut1_utc_s=float(t.dut1[0])))
        d = (es - top).at(t).distance().m
        rows.append(dict(case="cpi_poses lvlh vs skyfield", size=n, first_s=None, min_s=None, median_s=None,
                         error=float(np.max(np.abs(geo_sf.ref_range_m - d))), error_kind="m, range norm(los) vs skyfield distance"))
        print(f"{'  (range vs skyfield)':<34}{n:>9}{'':>11}{'':>11}   {rows[-1]['error']:.3g} (m)")
    offsets = np.random.default_rng(0).uniform(-7.5, 7.5, (64, 3))

    def turntable():
        return turntable_poses(FREQS, prf_hz=prf, n_pulses=n, rotation_rate_rad_s=0.02, max_cross_range_resolution_m=None)

    def err_turntable(g):
        t = g.slow_time_s[:, None]
        closed = turntable_ranges_m(offsets, g.slow_time_s, range_m=1e6, rotation_rate_rad_s=0.02)
        xp = offsets[:, 0] * np.cos(0.02 * t) - offsets[:, 1] * np.sin(0.02 * t)
        far = (xp ** 2 + offsets[:, 2] ** 2) / (2 * closed)
        return float(np.max(np.abs(1e6 + g.range_offsets_m(offsets) - closed - far)))

    add("turntable_poses", n, turntable, err_turntable, "m, vs closed form + far field")

    grid = np.datetime64(WEEK[0][:-1], "ns") + np.arange(0, 7 * 86400, 10) * np.timedelta64(1, "s")

    def look():
        return site.observe(sat, grid)

    if sf:
        ts, es, top = sf
        t = _sf_times(ts, grid)
        alt = (es - top).at(t).altaz()[0].degrees
        eop = EarthOrientation(ut1_utc_s=t.dut1)

        def look_eop():
            return site.observe(sat, grid, eop=eop)

        add("observe 7 days @ 10 s", grid.size, look_eop, lambda o: float(np.max(np.abs(o.elevation_deg - alt))),
            "deg elevation vs skyfield")
        t0, t1 = ts.from_datetimes([np.datetime64(w[:-1]).astype("datetime64[us]").item().replace(tzinfo=dt.timezone.utc) for w in WEEK])
        tt, ev = es.find_events(top, t0, t1, altitude_degrees=10.0)
        ref = np.array([np.datetime64(x.utc_datetime().replace(tzinfo=None), "ns") for x in tt])
        eop0 = EarthOrientation(ut1_utc_s=float(t0.dut1))

        def passes():
            return find_passes(sat, site, *WEEK, eop=eop0)

        def err_passes(ps):
            mine = np.array([x for p in ps for x in (p.rise, p.culmination, p.set)])
            if mine.size != ref.size:
                return float("inf")
            return float(np.max(np.abs((mine - ref) / np.timedelta64(1, "ns")))) * 1e-9

        add("find_passes 7 days, 10 deg mask", ref.size, passes, err_passes,
            "s, event times vs skyfield find_events (whose own rise/set miss 10 deg by ~0.02 deg)")
        ps = passes()
        crossings = [x for p in ps for x in (p.rise, p.set)]
        alt_at_mine = (es - top).at(_sf_times(ts, np.array(crossings))).altaz()[0].degrees
        rows.append(dict(case="  skyfield elevation at our rise/set", size=len(crossings), first_s=None, min_s=None,
                         median_s=None, error=float(np.max(np.abs(alt_at_mine - 10.0))), error_kind="deg from the 10 deg mask"))
        print(f"{rows[-1]['case']:<34}{len(crossings):>9}{'':>11}{'':>11}   {rows[-1]['error']:.3g} (deg)")
    else:
        add("observe 7 days @ 10 s", grid.size, look, lambda o: float("nan"), "no reference (skyfield missing)")
        add("find_passes 7 days, 10 deg mask", 0, lambda: find_passes(sat, site, *WEEK),
            lambda ps: float("nan"), "no reference (skyfield missing)")

    meta = _common.provenance(dev)
    try:
        import importlib.metadata

        meta["packages"]["skyfield"] = importlib.metadata.version("skyfield")
    except Exception:
        meta["packages"]["skyfield"] = None
    meta["note"] = ("host NumPy/sgp4 code; the OpenCL device is not used. Shared 2-core machine: timings are noisy. "
                    "Pass search: default grid step (period/100 = 56 s) plus Brent refinement of every extremum and crossing.")
    lines = [f"# Geometry benchmark ({meta['machine']})", "",
             f"{meta['date_utc']}, numpy {meta['packages']['numpy']}, sgp4 {meta['packages']['sgp4']}, "
             f"skyfield {meta['packages']['skyfield']}; host code, device not used; shared machine, noisy timings.", "",
             "| case | size | min ms | median ms | error | error is |", "|---|---:|---:|---:|---:|---|"]
    for r in rows:
        fmt = (lambda v: "" if v is None else f"{v * 1e3:.2f}")
        lines.append(f"| {r['case']} | {r['size']} | {fmt(r['min_s'])} | {fmt(r['median_s'])} | {r['error']:.3g} | {r['error_kind']} |")
    md = "\n".join(lines) + "\n"
    js, mdp = _common.write("geometry", dev, meta, rows, md)
    print(f"\nwrote {js} and {mdp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
