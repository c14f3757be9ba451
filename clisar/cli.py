"""Command-line interface: ``clisar devices``, ``clisar demo``.

A thin driver over the Python API; the only layer that prints.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from . import __version__

GIB = 1024.0**3


def _cmd_devices(args) -> int:
    from .device import devices

    infos = devices()
    if args.json:
        print(json.dumps([info.__dict__ for info in infos], indent=2))
        return 0
    if not infos:
        print("no OpenCL device found (install pocl-opencl-icd or a GPU driver's OpenCL ICD)")
        return 1
    for i in infos:
        print(f"{i.index}  {i.name}  [{i.type}]")
        print(f"     platform  {i.platform}  ({i.platform_version})")
        print(f"     compute units {i.compute_units}, memory {i.global_mem_bytes / GIB:.1f} GiB, "
              f"max allocation {i.max_alloc_bytes / GIB:.1f} GiB, fp64 {'yes' if i.fp64 else 'no'}")
    return 0


def _demo_scene(n_pulses: int, n_freqs: int, n_scatterers: int, seed: int = 0):
    """A turntable target at LEO range seen at X band: poses for echo_from_poses."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-7.5, 7.5, (n_scatterers, 3)) * np.array([1.0, 1.0, 0.2])
    amps = rng.uniform(0.5, 1.0, n_scatterers)
    freqs = 9.5e9 + 1.0e9 * np.arange(n_freqs) / n_freqs  # 1 GHz: 0.15 m range cells
    angle = np.linspace(-0.02, 0.02, n_pulses)  # 2.3° of rotation about the body z axis
    rot = np.zeros((n_pulses, 3, 3))
    rot[:, 0, 0] = rot[:, 1, 1] = np.cos(angle)
    rot[:, 0, 1], rot[:, 1, 0] = -np.sin(angle), np.sin(angle)
    rot[:, 2, 2] = 1.0
    los = np.tile([0.0, 8.0e5, 0.0], (n_pulses, 1))  # 800 km along y: y is range
    return offsets, amps, freqs, los, rot


def _cmd_demo(args) -> int:
    from .device import get_device
    from .echo import ACCURACY_BOUNDS, echo_from_poses

    print(f"clisar {__version__}: OpenCL devices")
    _cmd_devices(argparse.Namespace(json=False))
    dev = get_device(args.device)
    print(f"\nusing {dev.info.describe()}")
    n, m, k = args.pulses, args.freqs, args.scatterers
    offsets, amps, freqs, los, rot = _demo_scene(n, m, k)
    check = np.linspace(0, n - 1, 8).astype(int)
    t0 = time.perf_counter()
    ref = echo_from_poses(offsets, amps, freqs, los[check], rot[check], method="numpy", precision="double")
    t_ref = (time.perf_counter() - t0) * n / check.size
    print(f"echo of K = {k} scatterers, M = {m} frequencies x N = {n} pulses at 800 km, 9.5-10.5 GHz")
    print(f"{'method':<12}{'precision':<11}{'time':>10}{'terms/s':>12}{'rel. error':>12}  bound")
    print(f"{'numpy':<12}{'exact':<11}{t_ref:>9.3f}s{n * m * k / t_ref:>12.3g}{'-':>12}  (reference; time extrapolated from 8 pulses)")
    for method in ("recurrence", "direct"):
        for precision in ("single", "double"):
            if precision == "double" and not dev.fp64:
                continue
            echo_from_poses(offsets, amps, freqs, los, rot, method=method, precision=precision, device=dev)  # build
            t0 = time.perf_counter()
            s = echo_from_poses(offsets, amps, freqs, los, rot, method=method, precision=precision, device=dev)
            dt = time.perf_counter() - t0
            err = np.linalg.norm(s[:, check] - ref) / np.linalg.norm(ref)
            print(f"{method:<12}{precision:<11}{dt:>9.3f}s{n * m * k / dt:>12.3g}{err:>12.2g}  {ACCURACY_BOUNDS[precision]:.0e}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clisar", description="OpenCL ISAR simulation of space targets")
    parser.add_argument("--version", action="version", version=f"clisar {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("devices", help="list OpenCL devices")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_devices)

    p = sub.add_parser("demo", help="list devices and run the echo engine with timing and error")
    p.add_argument("--device", default=None, help="device selection (see `clisar devices`; default: CLISAR_DEVICE, then GPU, then CPU)")
    p.add_argument("--pulses", type=int, default=256)
    p.add_argument("--freqs", type=int, default=256)
    p.add_argument("--scatterers", type=int, default=4096)
    p.set_defaults(func=_cmd_demo)

    from .orbit import add_cli as add_orbit_cli

    add_orbit_cli(sub)
    from .models import add_cli as add_model_cli

    add_model_cli(sub)
    return parser


def main(argv=None) -> int:
    from .errors import ClisarError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ClisarError as exc:
        print(f"clisar: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
