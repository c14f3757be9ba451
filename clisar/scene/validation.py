"""Scene validation: each TOML value converted to its field's type and checked against the
field's choices and bounds (:func:`build_spec`, which builds any of the scene dataclasses from a
table, naming the key path and the closest valid key), and the checks that involve several keys
or another module's rules (:func:`cross_checks`: the TLE and its epoch, the motion errors, the
mesh file and its SHA-256, the methods an image formation takes, the extras the output formats
need).

It imports nothing from :mod:`clisar.scene.specs` at run time: the classes and the scenes to
check are passed in, so that the dataclasses can call it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import functools
import hashlib
import math
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ClisarError, ClisarValueError, SceneError
from ..imaging import methods as _methods

if TYPE_CHECKING:
    from .specs import ImagingSpec, Scene, TargetSpec

__all__ = ["build_spec", "cross_checks", "rekeyed", "file_sha256"]


@contextlib.contextmanager
def rekeyed(names: dict):
    """Re-raise a :class:`ClisarError` whose message starts with an argument name of
    ``names`` (``"A: ..."``) as a :class:`SceneError` naming the scene key (``"noise.A: ..."``):
    for errors only a later stage can see, so that the user reads the key they wrote."""
    try:
        yield
    except SceneError:
        raise
    except ClisarError as exc:
        text = str(exc)
        head, sep, rest = text.partition(":")
        if sep and head in names:
            raise SceneError(f"{names[head]}:{rest}") from None
        raise


def _closest(key: str, options) -> str:
    near = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f"; did you mean {near[0]!r}?" if near else f"; valid keys: {', '.join(options)}"


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _convert(path: str, f: dataclasses.Field, value):
    meta = f.metadata
    want = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if want == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{path}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise SceneError(f"{path}: expected a finite number, got {value!r}")
    elif want == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"{path}: expected an integer, got {value!r}")
    elif want == "str":
        if not isinstance(value, str):
            raise SceneError(f"{path}: expected a string, got {value!r}")
    elif want == "tuple":  # a TOML array (a list, or a tuple from another scene)
        if not isinstance(value, (list, tuple)):
            raise SceneError(f"{path}: expected a list, got {value!r}")
        value = tuple(value)
    elif want == "float | str":  # a number, or one of the named rules in choices
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise SceneError(f"{path}: expected a number or one of {', '.join(repr(c) for c in meta['choices'] if c)}, "
                             f"got {value!r}")
        if not isinstance(value, str):
            value = float(value)
            if not math.isfinite(value):
                raise SceneError(f"{path}: expected a finite number, got {value!r}")
    choices = meta.get("choices")
    if callable(choices):  # the registry's names: checked there, plug-ins included
        if not value:
            raise SceneError(f"{path}: expected at least one of {', '.join(repr(c) for c in choices())}, got []")
        for item in value:
            try:
                _methods.check_label(item, path)
            except ClisarValueError as exc:
                raise SceneError(str(exc)) from None
        choices = None
    if choices is not None and not (want == "float | str" and not isinstance(value, str)):
        items = value if isinstance(value, tuple) else [value]
        for item in items:
            if item not in choices:
                raise SceneError(f"{path}: expected one of {', '.join(repr(c) for c in choices)}, got {item!r}"
                                 + _closest(str(item), [c for c in choices if c]).replace("valid keys", "choices"))
        if isinstance(value, tuple) and not value:
            raise SceneError(f"{path}: expected at least one of {', '.join(repr(c) for c in choices)}, got []")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and isinstance(value, (int, float)):
        if value < lo or (meta.get("lo_open") and value == lo):
            raise SceneError(f"{path}: expected a value {'>' if meta.get('lo_open') else '>='} {lo}, got {value!r}")
    if hi is not None and isinstance(value, (int, float)) and value > hi:
        raise SceneError(f"{path}: expected a value <= {hi}, got {value!r}")
    if path.endswith("spin_axis") and (len(value) != 3 or not all(map(_finite, value))):
        raise SceneError(f"{path}: expected three finite numbers (a body axis), got {list(value)!r}")
    if path.endswith("orientation_deg") and value and (len(value) != 3 or not all(map(_finite, value))):
        raise SceneError(f"{path}: expected three finite angles [roll, pitch, yaw] in degrees (or [] for the model's "
                         f"own pose), got {value!r}")
    if want == "tuple" and meta.get("choices") is None and not all(map(_finite, value)):
        # the numeric lists: a NaN would surface later under another module's argument name
        raise SceneError(f"{path}: expected a list of finite numbers, got {list(value)!r}")
    return value


def build_spec(cls, data, path: str):
    """An instance of the scene dataclass ``cls`` from the table ``data`` (missing keys take their
    defaults; nested tables build their own dataclasses), ``path`` the table's dotted key path."""
    if not isinstance(data, dict):
        raise SceneError(f"{path or 'scene'}: expected a table of keys, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        where = f"{path}.{key}" if path else key
        if key not in fields:
            raise SceneError(f"{where}: unknown key" + _closest(key, fields))
        f = fields[key]
        if dataclasses.is_dataclass(f.default_factory() if f.default_factory is not dataclasses.MISSING else None):
            kwargs[key] = build_spec(type(f.default_factory()), value, where)
        else:
            kwargs[key] = _convert(where, f, value)
    return cls(**kwargs)


def cross_checks(scene: Scene) -> None:
    """Checks that involve several keys or another module's rules, so that a scene that passes
    validation never fails later on a value it holds."""
    t, r = scene.target, scene.radar
    if t.orbit == "tle" and not (t.tle.strip() or t.tle_file):
        raise SceneError("target.tle: expected TLE text or a target.tle_file, got neither")
    if t.tle_file and not Path(t.tle_file).expanduser().is_file():
        raise SceneError(f"target.tle_file: {t.tle_file!r} is not a readable file")
    if not r.bandwidth_hz < 2 * r.carrier_hz:
        raise SceneError(f"radar.bandwidth_hz: {r.bandwidth_hz:g} Hz puts the lowest frequency radar.carrier_hz − B/2 "
                         f"at {r.carrier_hz - r.bandwidth_hz / 2:g} Hz; expected a bandwidth below twice radar.carrier_hz "
                         f"({2 * r.carrier_hz:g} Hz)")
    if r.step_interval_s and r.step_interval_s * r.n_freqs > 1.0 / r.prf_hz * (1 + 1e-12):
        raise SceneError(f"radar.step_interval_s: {r.step_interval_s:g} s × radar.n_freqs = {r.n_freqs} steps is "
                         f"{r.step_interval_s * r.n_freqs:g} s, longer than the pulse interval 1/radar.prf_hz = "
                         f"{1.0 / r.prf_hz:g} s; expected at most {1.0 / (r.prf_hz * r.n_freqs):g} s (0: that)")
    if r.step_interval_s and r.step_timing != "stepped":
        raise SceneError(f"radar.step_interval_s: sets the step times of radar.step_timing = \"stepped\"; got "
                         f"{r.step_interval_s:g} s with step_timing = {r.step_timing!r}")
    if t.amplitude == "physical_optics" and t.scatterers != "facets":
        raise SceneError(f"target.scatterers: target.amplitude = physical_optics sums the return of each facet; "
                         f"expected scatterers = \"facets\", got {t.scatterers!r}")
    if r.polarization == "full" and t.amplitude != "sbr":
        raise SceneError(f"radar.polarization: \"full\" (the four channels) needs target.amplitude = \"sbr\", "
                         f"the only model with polarisation (target.amplitude = {t.amplitude!r} returns HH = VV and "
                         "no cross-polarisation); expected HH or VV, or target.amplitude = \"sbr\"")
    _check_channels(scene.imaging.channels, r.polarization)
    if r.polarization in ("HV", "VH") and t.amplitude != "sbr":
        raise SceneError(f"radar.polarization: {r.polarization} is a cross-polarised channel, which only "
                         f"target.amplitude = \"sbr\" models (target.amplitude = {t.amplitude!r} returns HH = VV and "
                         "no cross-polarisation); expected HH or VV, or target.amplitude = \"sbr\"")
    if scene.noise.snr_mode == "radar_equation":
        if not r.peak_power_w > 0:
            raise SceneError("radar.peak_power_w: noise.snr_mode = radar_equation needs the peak transmit power; got "
                             f"{r.peak_power_w!r} (0: not given)")
        if not (r.antenna_gain_db > 0 or r.antenna_diameter_m > 0):
            raise SceneError("radar.antenna_gain_db: noise.snr_mode = radar_equation needs the antenna gain "
                             "(or radar.antenna_diameter_m); got neither")
        from ..link import pulse_timing

        try:  # τ·PRF·M <= 0.2, for a given pulse width as for radar.duty_cycle
            pulse_timing(r)
        except ClisarValueError as exc:
            raise SceneError(str(exc)) from None
    if t.attitude == "spin" and not any(v != 0 for v in t.spin_axis):
        raise SceneError(f"target.spin_axis: expected a non-zero body axis to spin about, got {t.spin_axis!r}")
    if t.orbit == "tle":
        _check_tle(scene)
    _check_motion(scene)
    if t.model != "builtin" and not Path(t.model).expanduser().is_file():
        raise SceneError(f"target.model: {t.model!r} is neither \"builtin\" nor an existing mesh file")
    if t.model_sha256:
        _check_mesh_hash(t)
    if t.attitude == "spin" and t.spin_rate_deg_s == 0:
        raise SceneError("target.spin_rate_deg_s: attitude = spin needs a non-zero rate, got 0.0")
    if scene.imaging.fft == "mkl":
        import importlib.util

        if importlib.util.find_spec("mkl_fft") is None:
            raise SceneError("imaging.fft: 'mkl' needs the optional package mkl_fft (pip install 'clisar[mkl]', x86-64); "
                             "expected one of auto, vkfft, host without it")
    if scene.imaging.formation in ("polar", "backprojection"):
        _check_model_formation(scene.imaging)
    _check_output(scene)
    a = scene.aperture
    if a.pattern == "random" and not a.missing_fraction < 1:
        raise SceneError(f"aperture.missing_fraction: expected a fraction in [0, 1), got {a.missing_fraction!r}")
    if not scene.interval.start_utc and not scene.interval.search_from_utc and t.orbit == "tle":
        raise SceneError("interval.start_utc: expected a start time or interval.search_from_utc, got neither")


def _check_output(scene: Scene) -> None:
    """output.formats: each format's optional extra installed (the names are the field's choices)."""
    from ..formats import EXTRAS, missing_extra

    for fmt in dict.fromkeys(scene.output.formats):
        extra = missing_extra(fmt)
        if extra is not None:
            modules = " and ".join(EXTRAS[fmt][1])
            raise SceneError(f"output.formats: {fmt!r} needs the optional extra {extra} ({modules}), which is not "
                             f"installed: pip install '{extra}', or remove {fmt!r} from output.formats")


def _check_channels(channels: tuple, polarization: str) -> None:
    """imaging.channels: each channel once; with a single-channel radar.polarization only that
    channel (or the default ["hh"], which stands for the primary echo)."""
    twice = sorted({c for c in channels if channels.count(c) > 1})
    if twice:
        raise SceneError(f"imaging.channels: each channel at most once, got {', '.join(map(repr, twice))} twice")
    if polarization == "full":
        return
    own = polarization.lower()
    other = [c for c in channels if c != own]
    if other and tuple(channels) != ("hh",):
        raise SceneError(f"imaging.channels: radar.polarization = {polarization!r} makes the one channel {own!r}; "
                         f"{', '.join(map(repr, other))} needs radar.polarization = \"full\" (the four channels), "
                         f"expected [{own!r}]")


def _check_model_formation(im: ImagingSpec) -> None:
    """imaging.formation = "polar" | "backprojection": the methods and settings those models take."""
    form = im.formation
    if form == "backprojection" and im.backprojection == "factorized":
        if im.backprojection_kernel != "cubic":
            raise SceneError(f"imaging.backprojection_kernel: the factorized form interpolates its range profiles with "
                             f"the cubic kernel, got {im.backprojection_kernel!r}")
        if float(im.backprojection_oversample) != int(im.backprojection_oversample):
            raise SceneError(f"imaging.backprojection_oversample: the factorized form takes a whole oversampling "
                             f"factor, got {im.backprojection_oversample!r}")
    for label in im.methods:
        spec, _ = _methods.check_label(label, "imaging.methods")
        if form not in spec.formations:
            takes = [m.name for m in _methods.registered().values() if form in m.formations and m.lam != "none"]
            raise SceneError(f"imaging.formation: {form!r} images with rd and the sparse solvers "
                             f"{', '.join(takes[:-1])} and {takes[-1]}; imaging.methods has {label!r}, which needs "
                             f"formation = \"rd\" (or \"auto\")")
        if spec.lam != "none":
            settings = im.settings(label)
            if form == "backprojection" and im.backprojection == "factorized":
                raise SceneError(f"imaging.backprojection: the sparse solvers on the exact model take a form within "
                                 f"1e-3 of exact as their adjoint (auto, exact or interpolated); \"factorized\" is "
                                 f"stated to −30 dB, and imaging.methods has {label!r}")
            if settings.get("loss", "l2") != "l2":
                raise SceneError(f"imaging.formation: {spec.name} on the {form} model takes the l2 loss; imaging.methods "
                                 f"has {label!r}")
            if settings["lam"] == "min_entropy" or (settings["lam"] != "auto" and im.lam_scale != "max"):
                raise SceneError(f"imaging.lam: {spec.name} on the {form} model takes \"auto\" or a number relative to "
                                 f"λ_max (imaging.lam_scale = \"max\"), got lam = {settings['lam']!r}, "
                                 f"lam_scale = {im.lam_scale!r}")
            if settings.get("dft", "unitary") != "unitary":
                raise SceneError(f"imaging.dft: {spec.name} on the {form} model is stated with the unitary scaling, got "
                                 f"{settings['dft']!r}")


def _check_mesh_hash(t: TargetSpec) -> None:
    want = t.model_sha256.strip().lower()
    if len(want) != 64 or any(c not in "0123456789abcdef" for c in want):
        raise SceneError(f"target.model_sha256: expected 64 hexadecimal digits (a SHA-256), got {t.model_sha256!r}")
    if t.model == "builtin":
        raise SceneError("target.model_sha256: checks a mesh file, but target.model is \"builtin\"; leave it empty")
    got = file_sha256(Path(t.model).expanduser())
    if got != want:
        raise SceneError(f"target.model_sha256: {t.model!r} has SHA-256 {got[:16]}…, the scene expects {want[:16]}… "
                         "(the mesh changed since the scene was written); point target.model at the mesh the scene "
                         "was made with, or empty target.model_sha256 to accept this one")


def file_sha256(path: Path) -> str:
    """SHA-256 of a file, remembered per (path, size, modification time): a sweep validates one
    scene per case, and a large mesh need not be read for each."""
    st = path.stat()
    return _sha256_cached(str(path.resolve()), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _sha256_cached(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check_tle(scene: Scene) -> None:
    """Parse the TLE (checksums, fields) and check the interval against its epoch, naming the keys."""
    from ..orbit import Satellite

    t, iv = scene.target, scene.interval
    try:
        sat = (Satellite.from_tle_file(t.tle_file, select=t.tle_name or None) if t.tle_file else Satellite.from_tle(t.tle))
    except ClisarError as exc:
        key = "target.tle_file" if t.tle_file else "target.tle"
        if t.tle_file and str(exc).startswith("select:"):
            key = "target.tle_name"
        raise SceneError(f"{key}: {exc}") from None
    when, key = (iv.start_utc, "interval.start_utc") if iv.start_utc else (iv.search_from_utc, "interval.search_from_utc")
    if not when:
        return
    import numpy as np

    try:
        stamp = np.datetime64(when.strip().rstrip("Zz"), "ns")
    except ValueError:
        raise SceneError(f"{key}: expected an ISO 8601 UTC time such as 2025-01-28T11:40:00Z, got {when!r}") from None
    days = abs(float((stamp - np.datetime64(sat.epoch_utc, "ns")) / np.timedelta64(1, "D")))
    if days > iv.max_epoch_days:
        raise SceneError(f"{key}: {when!r} is {days:.1f} days from the epoch {sat.epoch_utc} of the {sat.name} TLE "
                         f"(at most interval.max_epoch_days = {iv.max_epoch_days:g}: SGP4 errors grow by 1-3 km per "
                         f"day); use a TLE from closer to that time (target.tle / target.tle_file), a time near its "
                         f"epoch, or raise interval.max_epoch_days to accept the larger errors")


def _check_motion(scene: Scene) -> None:
    """The [motion] table: shapes, the orbit-prediction models a scene can use, and a predicted
    TLE of the same satellite (the window check needs the geometry: the simulation does it)."""
    mo, t = scene.motion, scene.target
    if len(mo.velocity_error_m_s) != 3:
        raise SceneError(f"motion.velocity_error_m_s: expected 3 values [along track, radial, cross track] in m/s, "
                         f"got {list(mo.velocity_error_m_s)!r}")
    state = any((mo.along_track_error_m, mo.radial_error_m, mo.cross_track_error_m, *mo.velocity_error_m_s))
    tle_key = "motion.predicted_tle_file" if mo.predicted_tle_file else "motion.predicted_tle"
    predicted = bool(mo.predicted_tle.strip() or mo.predicted_tle_file)
    if (state or predicted) and t.orbit != "tle":
        key = tle_key if predicted else "motion.along_track_error_m"
        raise SceneError(f"{key}: orbit-prediction errors need an orbit (target.orbit = \"tle\"), got target.orbit = "
                         f"{t.orbit!r}; the range and phase errors apply to any scene")
    if state and predicted:
        raise SceneError(f"{tle_key}: the predicted orbit is either a second TLE or state errors "
                         "(motion.along_track_error_m, radial_error_m, cross_track_error_m, velocity_error_m_s), not both")
    if mo.predicted_tle_file and not Path(mo.predicted_tle_file).expanduser().is_file():
        raise SceneError(f"motion.predicted_tle_file: {mo.predicted_tle_file!r} is not a readable file")
    if predicted:
        from ..orbit import Satellite

        text = Path(mo.predicted_tle_file).expanduser().read_text() if mo.predicted_tle_file else mo.predicted_tle
        try:
            pred = Satellite.from_tle(text, warn_epoch_days=1e9)
        except ClisarError as exc:
            raise SceneError(f"{tle_key}: {exc}") from None
        true = (Satellite.from_tle_file(t.tle_file, select=t.tle_name or None) if t.tle_file
                else Satellite.from_tle(t.tle))
        if pred.catalog_number != true.catalog_number:
            raise SceneError(f"{tle_key}: a TLE of satellite {pred.catalog_number} ({pred.name}), but the target is "
                             f"{true.catalog_number} ({true.name}); expected a predicted TLE of the same satellite")
