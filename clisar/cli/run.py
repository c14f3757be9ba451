"""``clisar demo``, ``clisar run SCENE`` and ``clisar scene init``: run a scene end to end and write
its outputs, or write a scene file to start from."""

from __future__ import annotations

import sys
import time

from .._version import __version__
from .common import bad_input, device_from, metrics_table, shared_options

__all__ = ["STAGES", "add_cli"]

#: the stages :func:`clisar.pipeline.simulate` reports before the imaging methods
STAGES = ("target", "geometry", "visibility", "echo", "noise")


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
    from ..device import get_device
    from ..outputs import OutputFolder
    from ..pipeline import plan, run
    from ..report import write_outputs

    if args.seed is not None:
        scene = scene.replace(**{"scene.seed": args.seed})
    if args.device is not None:
        scene = scene.replace(**{"scene.device": args.device})
    dev = device_from(get_device, scene.device or None, "--device" if args.device is not None else "scene.device")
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
            from ..resources import check

            check(prepared.resources, device=dev, fraction=args.memory_fraction)
            print(f"fits this machine; the outputs would go to {folder.path}/ (checked: writable, "
                  f"{'replacing the previous outputs' if folder.path.is_dir() and any(folder.path.iterdir()) else 'new'})")
        except Exception as exc:
            print(f"would be refused: {exc}")
            return 2
        return 0
    # the stages, the reference solves (when there are methods), each method, writing
    results = len(scene.imaging.methods) * (len(scene.imaging.channels) if scene.radar.polarization == "full" else 1)
    progress = _Progress(args.quiet, total=len(STAGES) + bool(scene.imaging.methods) + results + 1)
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
        f"{result.simulation.echo_inputs.offsets_m.shape[0]} scatterers; "
        f"resolution {g.range_resolution_m:.3f} m (range) × "
        f"{g.cross_range_resolution_m:.3f} m (cross-range)")
    say("\n".join(metrics_table({name: m.metrics for name, m in result.methods.items()})))
    for warning in result.simulation.warnings:
        print(f"warning: {warning}", file=sys.stderr, flush=True)
    from .. import plotting

    figs = "figures" if plotting.available() else f"no figures: {plotting.INSTALL_HINT}"
    data = [name for name in files if name.startswith("data.")] + \
        ([f"{n} SICD images"] if (n := sum(name.endswith(".sicd") for name in files)) else [])
    say(f"\nwrote {len(files)} files to {args.out}/ (report.md, report.json, {figs}, {', '.join(data)}, scene.toml)")
    return 0


def _cmd_demo(args) -> int:
    from ..scene import DEFAULT_SCENE

    scene = DEFAULT_SCENE
    if args.amplitude is not None:  # physical optics sums facets; the other models keep the default edges
        scene = scene.replace(**{"target.amplitude": args.amplitude},
                              **({"target.scatterers": "facets"} if args.amplitude == "physical_optics" else {}))
    return _run_scene(scene, args)


def _cmd_run(args) -> int:
    from ..imaging.methods import load_plugins
    from ..scene import load_scene

    load_plugins()  # every method of the group clisar.methods, before the scene is checked
    return _run_scene(load_scene(args.scene), args)


def _cmd_scene_init(args) -> int:
    from pathlib import Path

    from .._io import write_atomic
    from ..scene import PRESETS, preset_scene, scene_to_toml

    text = scene_to_toml(preset_scene(args.preset))
    if args.preset != "x":
        text = f"# preset {args.preset}: {PRESETS[args.preset][0]}\n" + text
    if args.path in (None, "-"):
        print(text, end="")
        return 0
    if Path(args.path).exists() and not args.force:
        raise bad_input(f"path: {args.path!r} exists; choose another name or pass --force")
    if not Path(args.path).expanduser().absolute().parent.is_dir():
        raise bad_input(f"path: the folder of {args.path!r} does not exist; create it first or choose another path")
    write_atomic(args.path, text.encode())
    print(f"wrote the {'default' if args.preset == 'x' else args.preset + ' preset'} scene to {args.path}")
    return 0


def add_cli(subparsers, command) -> None:
    """Register ``demo``, ``run`` and ``scene init``; ``command(name, **kw)`` makes the subparser
    with the shared options."""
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
    p.add_argument("--amplitude", default=None, choices=("uniform", "area", "specular", "physical_optics", "sbr"),
                   help="the target's amplitude model (target.amplitude; default: the scene's, uniform): sbr traces "
                   "shooting and bouncing rays on the built-in satellite, so the image holds its multiple-bounce "
                   "returns and the report shows the single-bounce and SBR truth maps side by side (about 50 s more "
                   "on 2 cores); physical_optics sums the facets' PO returns")
    p.set_defaults(func=_cmd_demo)

    p = command("run", help="run a scene file and write the report")
    p.add_argument("scene", help="scene TOML file (start from `clisar scene init`)")
    run_options(p)
    p.set_defaults(func=_cmd_run)

    p = command("scene", help="scene files")
    ssub = p.add_subparsers(dest="scene_command", required=True, metavar="SUBCOMMAND")
    q = ssub.add_parser("init", help="write the default scene as a commented TOML file")
    shared_options(q, on_command=True)
    q.add_argument("path", nargs="?", default=None, help="file to write (default: print it)")
    q.add_argument("--force", action="store_true", help="overwrite an existing file")
    q.add_argument("--preset", default="x", choices=("x", "ku", "w"),
                   help="the radar: x (default: 10 GHz, 400 MHz, 0.375 m cells), ku (16.7 GHz, 2.1 GHz, 7.1 cm) or "
                   "w (96 GHz, 8 GHz, 1.9 cm); see docs/scene.md")
    q.set_defaults(func=_cmd_scene_init)
