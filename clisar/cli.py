"""Command-line interface: ``clisar demo | run | sweep | scene init | devices | passes | model | echo-check``.

A thin driver over the Python API; the only layer (with :mod:`clisar.report`) that prints.
Exit codes: 0 success, 2 bad input (one clear message, no traceback), 1 internal error,
3 a sweep finished with failed cases (recorded in its results), 130 interrupted.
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


class _Progress:
    """Stage lines on stderr with elapsed time (quiet: nothing)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.t0 = time.perf_counter()

    def __call__(self, stage: str) -> None:
        if not self.quiet:
            print(f"  [{time.perf_counter() - self.t0:6.2f} s] {stage} ...", file=sys.stderr, flush=True)


def _run_scene(scene, args) -> int:
    """Check everything that can be checked (device, target file, memory, output folder) before
    any work, run, then write the outputs as one transaction."""
    from .device import get_device
    from .outputs import OutputFolder
    from .pipeline import plan, run
    from .report import write_outputs

    if args.seed is not None:
        scene = scene.replace(**{"scene.seed": args.seed})
    if args.device is not None:
        scene = scene.replace(**{"scene.device": args.device})
    dev = _device(get_device, scene.device or None, "--device" if args.device is not None else "scene.device")
    say = (lambda *a: None) if args.quiet else print
    prepared = plan(scene, device=dev, memory_fraction=args.memory_fraction, check=not args.dry_run)
    folder = OutputFolder(args.out, force=args.force).check(expected_bytes=prepared.resources.output_bytes)
    if args.dry_run:
        folder.abort()
        print(f"clisar {__version__}: would run on {dev.info.describe()}")
        print("\n".join(prepared.lines()))
        try:
            from .resources import check

            check(prepared.resources, device=dev, fraction=args.memory_fraction)
            print(f"fits this machine; the outputs would go to {folder.path}/ (checked: writable, "
                  f"{'replacing the previous outputs' if folder.path.is_dir() and any(folder.path.iterdir()) else 'new'})")
        except Exception as exc:
            print(f"would be refused: {exc}")
            return 2
        return 0
    try:
        say(f"clisar {__version__}: scene {scene.name!r} on {dev.info.describe()}")
        result = run(scene, device=dev, progress=_Progress(args.quiet), prepared=prepared)
        _Progress(args.quiet)("writing outputs")
        files = write_outputs(result, args.out, device_description=dev.info.describe(), folder=folder)
    except BaseException:
        folder.abort()
        raise
    g = result.simulation.geometry
    say(f"\n{g.los_m.shape[0]} pulses × {result.simulation.freqs_hz.size} frequencies, "
        f"{result.simulation.scatterers.offsets_m.shape[0]} scatterers; resolution {g.range_resolution_m:.3f} m (range) × "
        f"{g.cross_range_resolution_m:.3f} m (cross-range)")
    w = max(8, *(len(n) + 1 for n in result.methods))
    say(f"{'method':<{w}}{'entropy':>9}{'contrast':>10}{'NMSE dB':>9}{'truth dB':>9}{'TBR dB':>8}{'iters':>7}{'time s':>9}")
    for name, m in result.methods.items():
        x = m.metrics
        say(f"{name:<{w}}{x['entropy']:>9.3f}{x['contrast']:>10.3f}{x['nmse_db']:>9.2f}{x['nmse_truth_db']:>9.2f}"
            f"{x['tbr_db']:>8.1f}{x['iterations']:>7d}{x['runtime_s']:>9.3f}")
    for warning in result.simulation.warnings:
        say(f"warning: {warning}")
    say(f"\nwrote {len(files)} files to {args.out}/ (report.md, report.json, figures, data.npz, data.mat, scene.toml)")
    return 0


def _device(get_device, selection, key: str):
    """The device, with a failed selection blamed on where it came from: the option or scene key
    given, else the CLISAR_DEVICE environment variable."""
    import os

    from .device import ENV_VAR
    from .errors import DeviceError

    try:
        return get_device(selection)
    except DeviceError as exc:
        where = key if selection else (f"{ENV_VAR}={os.environ[ENV_VAR]!r} (environment)" if os.environ.get(ENV_VAR) else "")
        raise _bad_input(f"{where}: {exc}" if where else str(exc)) from None


def _bad_input(message: str):
    from .errors import ClisarValueError

    return ClisarValueError(message)


def _cmd_demo(args) -> int:
    from .scene import DEFAULT_SCENE

    return _run_scene(DEFAULT_SCENE, args)


def _cmd_run(args) -> int:
    from .scene import load_scene

    return _run_scene(load_scene(args.scene), args)


def _cmd_scene_init(args) -> int:
    from pathlib import Path

    from ._io import write_atomic
    from .scene import DEFAULT_SCENE, scene_to_toml

    text = scene_to_toml(DEFAULT_SCENE)
    if args.path in (None, "-"):
        print(text, end="")
        return 0
    if Path(args.path).exists() and not args.force:
        raise _bad_input(f"path: {args.path!r} exists; choose another name or pass --force")
    if not Path(args.path).expanduser().absolute().parent.is_dir():
        raise _bad_input(f"path: the folder of {args.path!r} does not exist; create it first or choose another path")
    write_atomic(args.path, text.encode())
    print(f"wrote the default scene to {args.path}")
    return 0


def _cmd_echo_check(args) -> int:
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
    for method in ("nufft", "recurrence", "direct"):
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

    def common(p):
        p.add_argument("--device", default=None, help="device selection (see `clisar devices`; default: the scene's, "
                       "then CLISAR_DEVICE, then GPU, then CPU)")
        p.add_argument("--seed", type=int, default=None, help="override the scene's seed")
        p.add_argument("--out", default="clisar-out", help="output folder (default: clisar-out); written as a "
                       "whole at the end, so it holds either the previous outputs or all the new ones")
        p.add_argument("--force", action="store_true", help="replace the outputs of an earlier run in --out")
        p.add_argument("--dry-run", action="store_true", help="check the scene, device, memory and output folder, "
                       "print the plan and the memory estimate, and stop (writes nothing)")
        p.add_argument("--memory-fraction", type=float, default=None, help="refuse a scene whose estimated memory "
                       "exceeds this fraction of the available memory (default 0.8, or CLISAR_MEMORY_FRACTION)")
        p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
        p.add_argument("--verbose", "-v", action="store_true", help="tracebacks on internal errors")

    p = sub.add_parser("demo", help="run the built-in default scene (ISS pass, built-in satellite, 60%% of pulses "
                       "missing, Class A noise at -10 dB; rd, omp, admm, iadmm, iadmm_lad) and write the report")
    common(p)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("run", help="run a scene file and write the report")
    p.add_argument("scene", help="scene TOML file (start from `clisar scene init`)")
    common(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("scene", help="scene files")
    ssub = p.add_subparsers(dest="scene_command", required=True)
    q = ssub.add_parser("init", help="write the default scene as a commented TOML file")
    q.add_argument("path", nargs="?", default=None, help="file to write (default: print it)")
    q.add_argument("--force", action="store_true", help="overwrite an existing file")
    q.set_defaults(func=_cmd_scene_init)

    p = sub.add_parser("echo-check", help="run the echo engine with every method and precision: time and error "
                       "against the exact NumPy reference")
    p.add_argument("--device", default=None, help="device selection (see `clisar devices`)")
    p.add_argument("--pulses", type=int, default=256)
    p.add_argument("--freqs", type=int, default=256)
    p.add_argument("--scatterers", type=int, default=4096)
    p.set_defaults(func=_cmd_echo_check)

    from .orbit import add_cli as add_orbit_cli

    add_orbit_cli(sub)
    from .models import add_cli as add_model_cli

    add_model_cli(sub)
    from .imaging import add_cli as add_imaging_cli

    add_imaging_cli(sub)
    from .sweeps.cli import add_cli as add_sweep_cli

    add_sweep_cli(sub)
    return parser


def main(argv=None) -> int:
    from .errors import ClisarError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ClisarError as exc:
        print(f"clisar: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("clisar: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an internal error: one line, the traceback with --verbose
        if getattr(args, "verbose", False):
            raise
        print(f"clisar: internal error: {type(exc).__name__}: {exc} (run with --verbose for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
