"""``clisar reconstruct FILE``: image the sparse aperture of an .npz or .mat file (a run's data
file, or plain arrays), a NetCDF file (``.nc``) or a CPHD file (``.cphd``), and score it as a run's
report does."""

from __future__ import annotations

import json

import numpy as np

from ..formats import DATA_KEYS  # the array names read, first found wins (re-exported)
from .common import bad_input, device_from, metrics_table

__all__ = ["DATA_KEYS", "READERS", "add_cli", "read_input"]


def _cmd_reconstruct(args) -> int:
    """Image the sparse aperture of an .npz or .mat file (see :func:`_read_aperture`), print the
    run report's measures for it and write the image, its axes, the measures and the history to
    ``--output`` (default: :func:`_default_output`)."""
    import io
    from pathlib import Path

    from .._io import write_atomic
    from ..imaging import LAM_RULES, reconstruct
    from ..pipeline import score

    src = Path(args.input)
    try:
        lam = args.lam if args.lam in LAM_RULES else float(args.lam)
    except ValueError:
        raise bad_input(f"--lam: expected a number >= 0, 'auto' or 'min_entropy', got {args.lam!r}") from None
    from ..errors import ClisarValueError
    from ..imaging.methods import get_method

    try:
        spec = get_method(args.method, "--method")  # a plug-in's name too
    except ClisarValueError as exc:
        raise bad_input(str(exc)) from None
    engine = args.engine or ("opencl" if "opencl" in spec.engines else spec.engines[0])
    data, mask, truth, axes, arrays = read_input(src)
    geometry = _geometry_for(src, arrays, args.formation, args.backprojection)
    if geometry is not None:
        axes = {"geometry": geometry, "formation": args.formation, "backprojection": args.backprojection}
    # the name a run's report gives this method and data term (imaging.methods: iadmm, iadmm_lad)
    name = args.method if args.loss == "l2" else f"{args.method}_{args.loss}"
    out = Path(args.output) if args.output else _default_output(src, name)
    if not out.expanduser().absolute().parent.is_dir():
        raise bad_input(f"--output: the folder of {str(out)!r} does not exist; create it first")
    from ..device import get_device

    dev = device_from(get_device, args.device, "--device") if engine == "opencl" else None
    options = dict(method=args.method, loss=args.loss, lam=lam, lam_scale=args.lam_scale, dft=args.dft,
                   max_iter=args.max_iter, tol=args.tol, device=dev, fft=args.fft, engine=engine,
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
               if spec.lam == "lasso" else "")
    print(f"{name} on {res.device} (fft {res.fft}): {res.iterations} iterations, "
          f"{'converged' if res.converged else 'not converged'}, {res.runtime_s:.3f} s{lam_txt}")
    print(f"NMSE reference: {source}; truth: {'none in the file' if truth is None else 'the file’s truth map'}")
    print("\n".join(metrics_table({name: scores})))
    print(f"wrote {out}" + ("" if np.any(res.image) else " (a zero image)"))
    return 0


#: the readers of ``clisar reconstruct`` by suffix: (module, the optional extra it needs)
READERS = {".nc": ("clisar.formats.netcdf", "netcdf"), ".cphd": ("clisar.formats.cphd", "sarpy")}


def read_input(src) -> tuple:
    """(data, mask, truth, axes, arrays) of ``src`` by its suffix: .npz / .mat (:func:`_read_aperture`),
    .nc (``clisar.formats.netcdf.read_aperture``), .cphd (``clisar.formats.cphd.read_aperture``)."""
    import importlib

    suffix = src.suffix.lower()
    if suffix not in READERS:
        return _read_aperture(src)
    if not src.is_file():
        raise bad_input(f"input: {str(src)!r} is not a file")
    module, extra = READERS[suffix]
    try:
        reader = importlib.import_module(module)
        return reader.read_aperture(src)
    except ImportError as exc:
        raise bad_input(f"input: reading {suffix} files needs the optional extra {extra!r} ({exc}); "
                        f"pip install 'clisar[{extra}]'") from None


def _geometry_for(src, arrays: dict, formation: str, backprojection: str):
    """The CPIGeometry that ``--formation`` polar, backprojection or auto images on (None for rd):
    a CPHD file's (``clisar.formats.cphd.read_geometry``), else rebuilt from a run's data file
    (``freqs_hz``, ``slow_time_s``, ``los_m``, ``rotations``, the image plane and axes:
    :meth:`clisar.CPIGeometry.from_arrays`); a file without them is refused by name."""
    if formation == "rd":
        if backprojection != "auto":
            raise bad_input(f"--backprojection: sets the form of --formation backprojection, "
                            f"got --formation {formation}")
        return None
    if src.suffix.lower() == ".cphd":
        from ..formats.cphd import read_geometry

        return read_geometry(src)
    from ..errors import ClisarValueError
    from ..geometry import CPIGeometry

    needed = ("freqs_hz", "slow_time_s", "los_m", "rotations")
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise bad_input(f"--formation {formation}: needs the imaging geometry, and {str(src)!r} lacks "
                        f"{', '.join(missing)} (a run's data.npz / data.mat or a CPHD file has it); use --formation rd")
    try:
        return CPIGeometry.from_arrays({k: np.squeeze(v) if k not in ("los_m", "rotations") else v
                                        for k, v in arrays.items()})
    except ClisarValueError as exc:
        raise bad_input(f"--formation {formation}: cannot rebuild the geometry of {str(src)!r}: {exc}") from None


def _full_aperture_reference(arrays: dict, name: str, shape: tuple, upsample: int, options: dict) -> tuple:
    """(image or None, its setup s, where it came from): what a run measures ``nmse_db``
    against, the same method on the full-aperture noise-free echo: the file's
    ``reference_<name>`` where it is on this grid, else solved on its ``echo_clean``; None
    where neither is there or the image is all zero."""
    from ..imaging import reconstruct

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
    from ..outputs import MANIFEST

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


def _read_aperture(src):
    """(data, mask, truth, axes, arrays) from a ``clisar run`` data.npz / data.mat
    (``echo_noisy``, ``mask``, ``truth``, ``range_axis_m``, ``cross_range_axis_m``, and the
    ``reference_<method>`` images and ``echo_clean`` that :func:`_cmd_reconstruct` scores with)
    or any .npz / .mat holding ``data`` (M × N complex), optionally ``mask`` ((M, N) or (N,), any
    0/1 dtype) and ``truth``; ``arrays``: every array of the file by name."""
    if not src.is_file():
        raise bad_input(f"input: {str(src)!r} is not a file")
    try:
        if src.suffix.lower() == ".mat":
            import scipy.io

            arrays = {k: v for k, v in scipy.io.loadmat(src).items() if not k.startswith("__")}
        else:
            with np.load(src, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
    except Exception as exc:  # NumPy and SciPy report unreadable files with assorted exceptions
        raise bad_input(f"input: cannot read {str(src)!r} as .npz or .mat ({type(exc).__name__}: {exc})") from None
    from ..formats import aperture

    return aperture(arrays, str(src))  # its errors are the CLI's bad input (ClisarValueError)


def add_cli(subparsers, command) -> None:
    """Register ``reconstruct``; ``command(name, **kw)`` makes the subparser with the shared options."""
    from ..fft import FFT_PROVIDERS
    from ..imaging import DFTS, ENGINES, FORMATIONS, LAM_SCALES, LOSSES, METHODS, WINDOWS
    from ..imaging.bpforms import FORMS as BP_FORMS

    p = command("reconstruct", help="image a sparse aperture stored in an .npz or .mat file (a run's data.npz / "
                "data.mat, or arrays data, mask, truth), a NetCDF (.nc) or a CPHD (.cphd) file",
                description="Image the sparse aperture of a file written by `clisar run` (data.npz or data.mat: "
                "echo_noisy, mask, truth and the image axes in metres) or of any .npz / .mat holding data "
                "(M frequencies x N pulses, complex), optionally mask ((M, N) or (N,), 1 = observed) and truth "
                "(the image grid's truth map), a NetCDF file of a run (.nc, clisar[netcdf]) or a CPHD 1.x file (.cphd, "
                "clisar[sarpy]: FX domain, monostatic, one channel); writes the image, its axes and the iteration "
                "history as .npz.")
    p.add_argument("input", help="data.npz / data.mat of a run, an .npz / .mat with data [mask] [truth], a run's .nc, "
                   "or a .cphd file")
    p.add_argument("--method", default="iadmm", metavar="METHOD",
                   help=f"imaging method: {', '.join(METHODS)} or an installed plug-in's (default iadmm)")
    p.add_argument("--loss", default="l2", choices=LOSSES, help="data term of admm/iadmm/fista (lad, huber: robust to impulses)")
    p.add_argument("--lam", default="auto", help="λ: 'auto' (the noise rule), 'min_entropy', or a number read through --lam-scale")
    p.add_argument("--lam-scale", default="max", choices=LAM_SCALES, help="a numeric λ relative to λ_max, to the noise scale, or absolute")
    p.add_argument("--dft", default="unitary", choices=DFTS, help="DFT convention of the stated problem (λ and ρ in its units)")
    p.add_argument("--max-iter", type=int, default=None, help="iterations / atoms (default: the method's)")
    p.add_argument("--tol", type=float, default=None, help="stopping tolerance (default: the method's)")
    p.add_argument("--upsample", type=int, default=1, help="image grid refinement (2: twice the cells per axis)")
    p.add_argument("--window", default="none", choices=WINDOWS, help="range-Doppler window (rd only)")
    p.add_argument("--formation", default="rd", choices=FORMATIONS,
                   help="image formation: rd (range-Doppler, the Fourier model), polar (the true k-space samples), "
                   "backprojection (the exact geometry), auto (polar where migration exceeds a cell); all but rd need "
                   "the geometry: a CPHD file, or a run's data.npz / data.mat")
    p.add_argument("--backprojection", default="auto", choices=BP_FORMS,
                   help="form of --formation backprojection (auto: the fastest within 1e-3 of exact)")
    p.add_argument("--engine", default=None, choices=ENGINES, help="opencl (the device) or numpy (the reference); "
                   "default: the device where the method runs there")
    p.add_argument("--fft", default="auto", choices=FFT_PROVIDERS, help="FFT provider (auto: mkl or host on CPUs, vkfft on GPUs)")
    p.add_argument("-o", "--output", default=None, help="output .npz (default: INPUT with the suffix .<method>.npz, "
                   "or .<method>_<loss>.npz for a loss other than l2; for a run's data file, beside the run's folder: "
                   "out/demo/data.npz → out/demo.iadmm_lad.npz, since a --force run replaces the folder's contents)")
    p.set_defaults(func=_cmd_reconstruct)
