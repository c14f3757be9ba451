"""Command-line interface: ``clisar demo | run | sweep | scene init | reconstruct | devices |
passes | model | echo-check``.

A thin driver over the Python API; the only layer (with :mod:`clisar.report`) that prints.
Results go to stdout, progress and diagnostics to stderr. Shared options (``-q/--quiet``,
``-v/--verbose``, ``--debug``, ``--device``, ``--seed``) go before or after the command.
Exit codes: 0 success, 2 bad input (one clear message, no traceback; ``--debug`` shows it),
1 internal error or a check that failed (``echo-check`` above its bound), 3 a sweep finished
with failed cases (recorded in its results), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import numpy as np

from ._version import __version__

GIB = 1024.0**3
#: the stages :func:`clisar.pipeline.simulate` reports before the imaging methods
STAGES = ("target", "geometry", "visibility", "echo", "noise")


def _cmd_devices(args) -> int:
    from .device import NO_DEVICE_HINT, devices, get_device
    from .fft import describe_auto

    infos = devices()
    if args.json:
        print(json.dumps([info.__dict__ for info in infos], indent=2))
        return 0
    if not infos:
        print(f"clisar: error: no OpenCL device found: {NO_DEVICE_HINT}", file=sys.stderr)
        return 1
    for i in infos:
        print(f"{i.index}  {i.name}  [{i.type}]")
        print(f"     platform  {i.platform}  ({i.platform_version})")
        print(f"     compute units {i.compute_units}, memory {i.global_mem_bytes / GIB:.1f} GiB, "
              f"max allocation {i.max_alloc_bytes / GIB:.1f} GiB, fp64 {'yes' if i.fp64 else 'no'}")
        print(f"     FFT (fft=\"auto\") {describe_auto(get_device(i.index))}")
    return 0


class _Progress:
    """Progress on stderr: a tqdm bar over the ``total`` stages on a terminal (when tqdm is
    installed), plain stage lines with the elapsed time otherwise; nothing when quiet."""

    def __init__(self, quiet: bool, total: int | None = None):
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self.bar = None
        if not quiet and total and sys.stderr.isatty():
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, file=sys.stderr, unit="stage", leave=False,
                                bar_format="{desc:<28}{bar:24}| {n_fmt}/{total_fmt} stages [{elapsed}]")

    def __call__(self, stage: str) -> None:
        if self.quiet:
            return
        if self.bar is not None:
            if self.bar.desc:  # the previous stage is done
                self.bar.update(1)
            self.bar.set_description_str(stage)
            return
        print(f"  [{time.perf_counter() - self.t0:6.2f} s] {stage} ...", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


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
    # -q drops progress only: results stay on stdout, warnings on stderr
    say = print
    note = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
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
    # the stages, the reference solves (when there are methods), each method, writing
    progress = _Progress(args.quiet, total=len(STAGES) + bool(scene.imaging.methods) + len(scene.imaging.methods) + 1)
    try:
        note(f"clisar {__version__}: scene {scene.name!r} on {dev.info.describe()}")
        if args.verbose:
            note("\n".join(prepared.lines()))
        result = run(scene, device=dev, progress=progress, prepared=prepared)
        progress("writing outputs")
        files = write_outputs(result, args.out, device_description=dev.info.describe(), folder=folder)
    except BaseException:
        folder.abort()
        raise
    finally:
        progress.close()
    g = result.simulation.geometry
    say(f"\n{g.los_m.shape[0]} pulses × {result.simulation.freqs_hz.size} frequencies, "
        f"{result.simulation.scatterers.offsets_m.shape[0]} scatterers; resolution {g.range_resolution_m:.3f} m (range) × "
        f"{g.cross_range_resolution_m:.3f} m (cross-range)")
    say("\n".join(metrics_table({name: m.metrics for name, m in result.methods.items()})))
    for warning in result.simulation.warnings:
        print(f"warning: {warning}", file=sys.stderr, flush=True)
    from . import plotting

    figs = "figures" if plotting.available() else f"no figures: {plotting.INSTALL_HINT}"
    say(f"\nwrote {len(files)} files to {args.out}/ (report.md, report.json, {figs}, data.npz, data.mat, scene.toml)")
    return 0


#: the results table's columns: (metrics key, header as in report.md, width, format)
TABLE_COLUMNS = (("entropy", "entropy", 9, ".3f"), ("contrast", "contrast", 10, ".3f"),
                 ("nmse_db", "NMSE dB", 9, ".2f"), ("nmse_truth_db", "NMSE vs truth dB", 18, ".2f"),
                 ("tbr_db", "TBR dB", 8, ".1f"), ("iterations", "iterations", 12, "d"),
                 ("runtime_s", "run time s", 12, ".3f"), ("setup_s", "setup s", 9, ".3f"))


def metrics_table(rows: dict) -> list:
    """The lines of the results table, {method name: metrics} as :func:`clisar.pipeline.score`
    gives them, with report.md's labels; a metric a row lacks prints as "–"."""
    w = max(8, *(len(n) + 1 for n in rows))
    lines = [f"{'method':<{w}}" + "".join(f"{label:>{width}}" for _, label, width, _ in TABLE_COLUMNS)]
    for name, x in rows.items():
        cells = [format(x[key], fmt) if x.get(key) is not None else "–" for key, _, _, fmt in TABLE_COLUMNS]
        lines.append(f"{name:<{w}}" + "".join(f"{c:>{width}}" for c, (_, _, width, _) in zip(cells, TABLE_COLUMNS)))
    return lines


def _device(get_device, selection, key: str):
    """The device, with a failed selection blamed on where it came from: the option or scene key
    given, else the CLISAR_DEVICE environment variable."""
    import os

    from .device import ENV_VAR, PYOPENCL_ENV_VAR
    from .errors import DeviceError

    try:
        return get_device(selection)
    except DeviceError as exc:
        env = next((v for v in (ENV_VAR, PYOPENCL_ENV_VAR) if os.environ.get(v, "").strip()), None)
        where = key if selection else (f"{env}={os.environ[env]!r} (environment)" if env else "")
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
    from .scene import PRESETS, preset_scene, scene_to_toml

    text = scene_to_toml(preset_scene(args.preset))
    if args.preset != "x":
        text = f"# preset {args.preset}: {PRESETS[args.preset][0]}\n" + text
    if args.path in (None, "-"):
        print(text, end="")
        return 0
    if Path(args.path).exists() and not args.force:
        raise _bad_input(f"path: {args.path!r} exists; choose another name or pass --force")
    if not Path(args.path).expanduser().absolute().parent.is_dir():
        raise _bad_input(f"path: the folder of {args.path!r} does not exist; create it first or choose another path")
    write_atomic(args.path, text.encode())
    print(f"wrote the {'default' if args.preset == 'x' else args.preset + ' preset'} scene to {args.path}")
    return 0


def _cmd_echo_check(args) -> int:
    from .device import get_device
    from .echo import ACCURACY_BOUNDS, NUFFT_DEFAULT_EPS, echo_from_poses, example_poses

    print(f"clisar {__version__}: OpenCL devices")
    _cmd_devices(argparse.Namespace(json=False))
    dev = _device(get_device, args.device, "--device")
    print(f"\nusing {dev.info.describe()}")
    n, m, k = args.pulses, args.freqs, args.scatterers
    offsets, amps, freqs, los, rot = example_poses(n, m, k)
    check = np.linspace(0, n - 1, 8).astype(int)
    t0 = time.perf_counter()
    ref = echo_from_poses(offsets, amps, freqs, los[check], rot[check], method="numpy", precision="double")
    t_ref = (time.perf_counter() - t0) * n / check.size
    print(f"echo of K = {k} scatterers, M = {m} frequencies x N = {n} pulses at 800 km, 9.5-10.5 GHz")
    print(f"{'method':<12}{'precision':<11}{'time':>10}{'terms/s':>12}{'rel. error':>12}  bound")
    print(f"{'numpy':<12}{'exact':<11}{t_ref:>9.3f}s{n * m * k / t_ref:>12.3g}{'-':>12}  (reference; time extrapolated from 8 pulses)")
    failed = 0
    for method in ("nufft", "recurrence", "direct"):
        for precision in ("single", "double"):
            if precision == "double" and not dev.fp64:
                continue
            echo_from_poses(offsets, amps, freqs, los, rot, method=method, precision=precision, device=dev)  # build
            t0 = time.perf_counter()
            s = echo_from_poses(offsets, amps, freqs, los, rot, method=method, precision=precision, device=dev)
            dt = time.perf_counter() - t0
            err = np.linalg.norm(s[:, check] - ref) / np.linalg.norm(ref)
            # the NUFFT's bound is 3·eps at its default eps; the others meet ACCURACY_BOUNDS
            bound = 3 * NUFFT_DEFAULT_EPS[precision] if method == "nufft" else ACCURACY_BOUNDS[precision]
            ok = err <= bound
            failed += not ok
            print(f"{method:<12}{precision:<11}{dt:>9.3f}s{n * m * k / dt:>12.3g}{err:>12.2g}  {bound:.0e}"
                  f"{'' if ok else '  ABOVE THE BOUND'}")
    if failed:
        print(f"clisar: error: {failed} result(s) above their accuracy bound on {dev.info.describe()}", file=sys.stderr)
        return 1
    return 0



def _cmd_reconstruct(args) -> int:
    """Image the sparse aperture of an .npz or .mat file (see :func:`_read_aperture`), print the
    run report's measures for it and write the image, its axes, the measures and the history to
    ``--output`` (default: :func:`_default_output`)."""
    import io
    from pathlib import Path

    from ._io import write_atomic
    from .imaging import LAM_RULES, reconstruct
    from .pipeline import score

    src = Path(args.input)
    try:
        lam = args.lam if args.lam in LAM_RULES else float(args.lam)
    except ValueError:
        raise _bad_input(f"--lam: expected a number >= 0, 'auto' or 'min_entropy', got {args.lam!r}") from None
    data, mask, truth, axes, arrays = _read_aperture(src)
    # the name a run's report gives this method and data term (imaging.methods: iadmm, iadmm_lad)
    name = args.method if args.loss == "l2" else f"{args.method}_{args.loss}"
    out = Path(args.output) if args.output else _default_output(src, name)
    if not out.expanduser().absolute().parent.is_dir():
        raise _bad_input(f"--output: the folder of {str(out)!r} does not exist; create it first")
    from .device import get_device

    dev = _device(get_device, args.device, "--device") if args.engine == "opencl" else None
    options = dict(method=args.method, loss=args.loss, lam=lam, lam_scale=args.lam_scale, dft=args.dft,
                   max_iter=args.max_iter, tol=args.tol, device=dev, fft=args.fft, engine=args.engine,
                   upsample=args.upsample, window=args.window, **axes)
    reference, ref_setup_s, source = _full_aperture_reference(arrays, name, data.shape, args.upsample, options)
    # the history's NMSE against the full-aperture image where there is one, as in a run's figures
    res = reconstruct(data, mask, truth=reference if reference is not None else truth, **options)
    scores = {**score(res.image, reference=reference, truth=truth), "iterations": int(res.iterations),
              "runtime_s": res.runtime_s, "setup_s": res.setup_s + ref_setup_s}
    buf = io.BytesIO()
    np.savez(buf, image=res.image, range_axis=res.range_axis, cross_range_axis=res.cross_range_axis,
             axis_unit=np.array(res.axis_unit), metrics=np.array(json.dumps(scores)),
             **{f"history_{k}": getattr(res.history, k) for k in ("objective", "primal_residual", "dual_residual",
                                                                    "penalty", "wall_s", "nmse")})
    write_atomic(out, buf.getvalue())
    lam_txt = (f", λ = {res.lam:.4g} ({res.lam_rule}; {res.lam_rel:.3g}·λ_max), loss {res.loss}"
               if res.method in ("admm", "iadmm", "fista") else "")
    print(f"{name} on {res.device} (fft {res.fft}): {res.iterations} iterations, "
          f"{'converged' if res.converged else 'not converged'}, {res.runtime_s:.3f} s{lam_txt}")
    print(f"NMSE reference: {source}; truth: {'none in the file' if truth is None else 'the file’s truth map'}")
    print("\n".join(metrics_table({name: scores})))
    print(f"wrote {out}" + ("" if np.any(res.image) else " (a zero image)"))
    return 0


def _full_aperture_reference(arrays: dict, name: str, shape: tuple, upsample: int, options: dict) -> tuple:
    """(image or None, its setup s, where it came from): what a run measures ``nmse_db``
    against, the same method on the full-aperture noise-free echo: the file's
    ``reference_<name>`` where it is on this grid, else solved on its ``echo_clean``; None
    where neither is there or the image is all zero."""
    from .imaging import reconstruct

    stored = arrays.get(f"reference_{name}")
    if stored is not None and stored.shape == (shape[0] * upsample, shape[1] * upsample):
        image, setup_s, source = stored, 0.0, "the file's full-aperture image"
    elif np.shape(arrays.get("echo_clean")) == shape:
        ref = reconstruct(arrays["echo_clean"], np.ones(shape, bool), **options)
        image, setup_s, source = ref.image, ref.setup_s, f"the full-aperture image of echo_clean ({ref.runtime_s:.3f} s)"
    else:
        return None, 0.0, "none in the file"
    return (image, setup_s, source) if np.any(image) else (None, setup_s, source + ", all zero")


def _default_output(src, name: str):
    """Where ``clisar reconstruct`` writes by default: beside the input as
    ``<input>.<name>.npz``, except for a file of a run's output folder (one its manifest lists),
    whose contents a later ``--force`` run replaces as a whole: then beside that folder, as
    ``<folder>.<name>.npz`` (out/demo/data.npz → out/demo.iadmm_lad.npz)."""
    from .outputs import MANIFEST

    manifest = src.parent / MANIFEST
    try:
        listed = src.name in {f["name"] for f in json.loads(manifest.read_text())["files"]}
    except (OSError, ValueError, KeyError, TypeError):  # no manifest, or not one clisar wrote
        listed = False
    if listed:
        folder = src.parent
        if folder.name in ("", ".", ".."):  # the run's folder named by a path without its name
            folder = folder.expanduser().resolve()
        return folder.parent / f"{folder.name}.{name}.npz"
    return src.with_suffix(f".{name}.npz")


#: array names read by ``clisar reconstruct``, first found wins: the run outputs' names, then plain ones
DATA_KEYS = ("echo_noisy", "data")


def _read_aperture(src):
    """(data, mask, truth, axes, arrays) from a ``clisar run`` data.npz / data.mat
    (``echo_noisy``, ``mask``, ``truth``, ``range_axis_m``, ``cross_range_axis_m``, and the
    ``reference_<method>`` images and ``echo_clean`` that :func:`_cmd_reconstruct` scores with)
    or any .npz / .mat holding ``data`` (M × N complex), optionally ``mask`` ((M, N) or (N,), any
    0/1 dtype) and ``truth``; ``arrays``: every array of the file by name."""
    if not src.is_file():
        raise _bad_input(f"input: {str(src)!r} is not a file")
    try:
        if src.suffix.lower() == ".mat":
            import scipy.io

            arrays = {k: v for k, v in scipy.io.loadmat(src).items() if not k.startswith("__")}
        else:
            with np.load(src, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
    except Exception as exc:  # NumPy and SciPy report unreadable files with assorted exceptions
        raise _bad_input(f"input: cannot read {str(src)!r} as .npz or .mat ({type(exc).__name__}: {exc})") from None
    key = next((k for k in DATA_KEYS if k in arrays), None)
    if key is None:
        raise _bad_input(f"input: {str(src)!r} holds no array named {' or '.join(map(repr, DATA_KEYS))} "
                         f"(M frequencies x N pulses); found {sorted(arrays)}")
    data = np.asarray(arrays[key])
    mask = np.asarray(arrays["mask"]) if "mask" in arrays else np.ones(data.shape[-1], bool)
    if mask.ndim == 2 and mask.shape[0] == 1 and data.shape[-1] == mask.shape[1] and data.shape[0] != 1:
        mask = mask[0]  # MATLAB stores a vector as a 1 × N matrix
    truth = np.asarray(arrays["truth"]) if "truth" in arrays else None
    axes = {}
    if "range_axis_m" in arrays and "cross_range_axis_m" in arrays:
        axes = dict(range_axis_m=np.ravel(arrays["range_axis_m"]), cross_range_axis_m=np.ravel(arrays["cross_range_axis_m"]))
    return data, mask, truth, axes, arrays


def _split_negative_values(argv):
    """``--site -33.9,18.4,10`` → ``--site=-33.9,18.4,10``: argparse takes a value that starts with
    '-' for an option unless it is a plain negative number."""
    out, it = [], iter(argv)
    for a in it:
        if a in NEGATIVE_VALUE_OPTIONS:
            nxt = next(it, None)
            if nxt is None:
                out.append(a)
            elif nxt.startswith("-") and len(nxt) > 1 and (nxt[1].isdigit() or nxt[1] == "."):
                out.append(f"{a}={nxt}")
            else:
                out += [a, nxt]
        else:
            out.append(a)
    return out


#: options whose values may start with a minus sign (coordinates)
NEGATIVE_VALUE_OPTIONS = ("--site",)


def _shared_options(parser, *, on_command: bool) -> None:
    """-q/-v/--debug/--device/--seed on the top-level parser and, with SUPPRESS defaults (so an
    option given before the command is not reset), on every command."""
    def default(value):
        return argparse.SUPPRESS if on_command else value

    g = parser.add_argument_group("shared options (before or after the command)")
    g.add_argument("-q", "--quiet", action="store_true", default=default(False), help="no progress: results still go to stdout, warnings and errors to stderr")
    g.add_argument("-v", "--verbose", action="store_true", default=default(False),
                   help="say more: the plan before a run, kernel compilations")
    g.add_argument("--debug", action="store_true", default=default(False), help="show the traceback of any error")
    g.add_argument("--device", default=default(None), help="OpenCL device: a 'P:D' index, gpu, cpu or a name "
                   "substring (see `clisar devices`; default: the scene's, then CLISAR_DEVICE, then PYOPENCL_CTX, "
                   "then the first GPU, then the first CPU)")
    g.add_argument("--seed", type=int, default=default(None), help="override the scene's seed")


def build_parser() -> argparse.ArgumentParser:
    from .imaging import DFTS, ENGINES, LAM_SCALES, LOSSES, METHODS, WINDOWS
    from .fft import FFT_PROVIDERS

    parser = argparse.ArgumentParser(prog="clisar", description="OpenCL ISAR simulation of space targets and sparse imaging")
    parser.add_argument("--version", action="version", version=f"clisar {__version__}")
    _shared_options(parser, on_command=False)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, **kw):
        p = sub.add_parser(name, **kw)
        _shared_options(p, on_command=True)
        return p

    p = command("devices", help="list OpenCL devices")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_devices)

    def run_options(p):
        p.add_argument("-o", "--out", default="clisar-out", help="output folder (default: clisar-out); written as a "
                       "whole at the end, so it holds either the previous outputs or all the new ones")
        p.add_argument("--force", action="store_true", help="replace the outputs of an earlier run in --out")
        p.add_argument("--dry-run", action="store_true", help="check the scene, device, memory and output folder, "
                       "print the plan and the memory estimate, and stop (writes nothing)")
        p.add_argument("--memory-fraction", type=float, default=None, help="refuse a scene whose estimated memory "
                       "exceeds this fraction of the available memory (default 0.8, or CLISAR_MEMORY_FRACTION)")

    p = command("demo", help="run the built-in default scene (ISS pass, built-in satellite, 60%% of pulses "
                "missing, Class A noise at -10 dB; rd, omp, admm, iadmm, iadmm_lad) and write the report")
    run_options(p)
    p.set_defaults(func=_cmd_demo)

    p = command("run", help="run a scene file and write the report")
    p.add_argument("scene", help="scene TOML file (start from `clisar scene init`)")
    run_options(p)
    p.set_defaults(func=_cmd_run)

    p = command("scene", help="scene files")
    ssub = p.add_subparsers(dest="scene_command", required=True, metavar="SUBCOMMAND")
    q = ssub.add_parser("init", help="write the default scene as a commented TOML file")
    _shared_options(q, on_command=True)
    q.add_argument("path", nargs="?", default=None, help="file to write (default: print it)")
    q.add_argument("--force", action="store_true", help="overwrite an existing file")
    q.add_argument("--preset", default="x", choices=("x", "ku", "w"),
                   help="the radar: x (default: 10 GHz, 400 MHz, 0.375 m cells), ku (16.7 GHz, 2.1 GHz, 7.1 cm) or "
                   "w (96 GHz, 8 GHz, 1.9 cm); see docs/scene.md")
    q.set_defaults(func=_cmd_scene_init)

    p = command("reconstruct", help="image a sparse aperture stored in an .npz or .mat file (a run's data.npz / "
                "data.mat, or arrays data, mask, truth)",
                description="Image the sparse aperture of a file written by `clisar run` (data.npz or data.mat: "
                "echo_noisy, mask, truth and the image axes in metres) or of any .npz / .mat holding data "
                "(M frequencies x N pulses, complex), optionally mask ((M, N) or (N,), 1 = observed) and truth "
                "(the image grid's truth map); writes the image, its axes and the iteration history as .npz.")
    p.add_argument("input", help="data.npz / data.mat of a run, or an .npz / .mat with data [mask] [truth]")
    p.add_argument("--method", default="iadmm", choices=METHODS, help="imaging method (default iadmm)")
    p.add_argument("--loss", default="l2", choices=LOSSES, help="data term of admm/iadmm/fista (lad, huber: robust to impulses)")
    p.add_argument("--lam", default="auto", help="λ: 'auto' (the noise rule), 'min_entropy', or a number read through --lam-scale")
    p.add_argument("--lam-scale", default="max", choices=LAM_SCALES, help="a numeric λ relative to λ_max, to the noise scale, or absolute")
    p.add_argument("--dft", default="unitary", choices=DFTS, help="DFT convention of the stated problem (λ and ρ in its units)")
    p.add_argument("--max-iter", type=int, default=None, help="iterations / atoms (default: the method's)")
    p.add_argument("--tol", type=float, default=None, help="stopping tolerance (default: the method's)")
    p.add_argument("--upsample", type=int, default=1, help="image grid refinement (2: twice the cells per axis)")
    p.add_argument("--window", default="none", choices=WINDOWS, help="range-Doppler window (rd only)")
    p.add_argument("--engine", default="opencl", choices=ENGINES, help="opencl (the device) or numpy (the reference)")
    p.add_argument("--fft", default="auto", choices=FFT_PROVIDERS, help="FFT provider (auto: mkl or host on CPUs, vkfft on GPUs)")
    p.add_argument("-o", "--output", default=None, help="output .npz (default: INPUT with the suffix .<method>.npz, "
                   "or .<method>_<loss>.npz for a loss other than l2; for a run's data file, beside the run's folder: "
                   "out/demo/data.npz → out/demo.iadmm_lad.npz, since a --force run replaces the folder's contents)")
    p.set_defaults(func=_cmd_reconstruct)

    p = command("echo-check", help="run the echo engine with every method and precision: time and error "
                "against the exact NumPy reference; exit 1 when a result exceeds its bound")
    p.add_argument("--pulses", type=int, default=256, help="N pulses (default 256)")
    p.add_argument("--freqs", type=int, default=256, help="M frequencies (default 256)")
    p.add_argument("--scatterers", type=int, default=4096, help="K scatterers (default 4096)")
    p.set_defaults(func=_cmd_echo_check)

    from .models import add_cli as add_model_cli
    from .orbit import add_cli as add_orbit_cli
    from .sweeps.cli import add_cli as add_sweep_cli

    for add in (add_orbit_cli, add_model_cli, add_sweep_cli):
        add(sub, command)
    return parser


class _NoticeHandler(logging.Handler):
    """The library's notices (logger "clisar", e.g. a kernel compilation) on stderr, above a
    progress bar when one is shown."""

    def emit(self, record: logging.LogRecord) -> None:
        text = f"  {record.getMessage()}"
        if sys.stderr.isatty():
            try:
                from tqdm import tqdm

                tqdm.write(text, file=sys.stderr)
                return
            except ImportError:
                pass
        print(text, file=sys.stderr, flush=True)


def _configure_notices(args) -> None:
    log = logging.getLogger("clisar")
    if not any(isinstance(h, _NoticeHandler) for h in log.handlers):
        log.addHandler(_NoticeHandler())  # (a CLI process's root logger has no handler to repeat it)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    log.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)


def main(argv=None) -> int:
    """Run one command; returns its exit code. A Ctrl-C anywhere in it returns 130 (also one
    landing in parsing, or wrapped in another exception). Called as the process's own command line
    (``argv`` None), SIGINT is ignored once the code is known: the interpreter restores the
    default action while it shuts down, so a Ctrl-C then would end the process by the signal
    instead of with its code (a finished run's outputs are in place by then); an interrupted
    process leaves at once with 130 (os._exit), without that shutdown."""
    import signal

    from .errors import ClisarError

    process = argv is None

    def settled(code: int) -> int:
        if process:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        return code

    def interrupted() -> int:
        settled(130)  # first: a second Ctrl-C must not cut this message short
        print("clisar: interrupted", file=sys.stderr)
        if process:
            # a library stopped mid-way (an import, a figure half drawn) can leave state that the
            # interpreter's shutdown trips over: rarely a fatal error (SIGABRT) or an exit by
            # SIGINT. The outputs are settled (the transaction aborted, or committed whole), the
            # lock released: leave without that shutdown.
            import os

            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        return 130

    def caused_by_interrupt(exc: BaseException) -> bool:
        # a Ctrl-C that Python or a library wrapped in another exception (during an import, a
        # class body's __set_name__ turns it into a RuntimeError)
        seen = set()
        while exc is not None and id(exc) not in seen:
            if isinstance(exc, KeyboardInterrupt):
                return True
            seen.add(id(exc))
            exc = exc.__cause__ or exc.__context__
        return False

    args = None
    try:
        argv = _split_negative_values(sys.argv[1:] if argv is None else list(argv))
        args = build_parser().parse_args(argv)
        _configure_notices(args)
        return settled(int(args.func(args) or 0))
    except ClisarError as exc:
        if caused_by_interrupt(exc):
            return interrupted()
        if getattr(args, "debug", False):
            raise
        print(f"clisar: error: {exc}", file=sys.stderr)
        return settled(2)
    except KeyboardInterrupt:
        return interrupted()
    except Exception as exc:  # an internal error: one line, the traceback with --debug
        if caused_by_interrupt(exc):
            return interrupted()
        if getattr(args, "debug", False):
            raise
        print(f"clisar: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", file=sys.stderr)
        return settled(1)


if __name__ == "__main__":
    sys.exit(main())
