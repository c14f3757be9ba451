"""End to end: scene → geometry → scatterers → echo → mask/noise → imaging → metrics.

The only module that knows every stage. :func:`simulate` makes the data, :func:`image` judges
the methods on it, :func:`run` does both. Nothing here prints or plots (see :mod:`clisar.report`).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from . import aperture, detection, geometry, metrics, motion, noise, optics, orbit, resources, target
from .device import get_device
from .constants import C_M_S
from .echo import echo_from_poses
from .link import LinkBudget
from .motion import MotionHistory, apply_motion_errors
from .imaging import ImagingResult, reconstruct
from .scene import Scene, SceneError, rekeyed, scene_to_dict
from .models import BUILTIN_YAW_DEG, body_orientation  # noqa: F401  (public here too)
from .sbr_scene import FULL_CHANNELS, SbrCentres

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

__all__ = ["Plan", "Simulation", "MethodResult", "RunResult", "PointTarget", "plan", "simulate", "image", "image_many", "run", "score",
           "detection_measures", "point_targets", "impulse_measures", "radar_frequencies", "image_cross_range_axis_m",
           "ISOLATION_CELLS", "MAX_POINT_TARGETS", "IMPULSE_EXTENT_CELLS", "VISIBLE_AMPLITUDES_MAX"]


#: above this many (pulse, scatterer) pairs :meth:`Simulation.arrays` leaves out the per-pulse
#: visible amplitudes
VISIBLE_AMPLITUDES_MAX = 1 << 25


@dataclasses.dataclass
class Simulation:
    """Everything simulated for one scene.

    ``clean``: (M, N) full-aperture, noise-free echo; ``mask``: (M, N) bool (True = observed);
    ``noisy``: the observed echo with noise (zeros where unobserved); ``truth``: (M, N) truth map
    on the image grid (rows = range, columns = cross-range, fftshifted like every image), the
    summed visible amplitude of the scatterers falling in each cell (``truth_dropped``: how many
    visible scatterers fall outside the window and are not in it); ``noise_power``: the total
    noise power per sample (with ``noise.snr_mode = "radar_equation"`` the mean over the pulses;
    ``noise_power_per_pulse`` is then each pulse's thermal power k·T·F·B_n referred to the target,
    the noise-equivalent RCS, which is the Class A noise's Gaussian part under the default
    convention, so the total is larger by (1 + Γ)/Γ, and the total under ``noise.convention =
    "total"``); ``timings_s``: seconds per stage;
    ``warnings``: what the run warned about; ``motion``: with a ``[motion]`` table, the residual
    range and phase histories (:class:`clisar.motion.MotionHistory`) that ``noisy`` carries and
    ``clean`` (the reference) does not; ``sbr`` and ``truth_single_bounce``: with
    ``target.amplitude = "sbr"``, the equivalent scattering centres (:class:`clisar.sbr_scene.SbrCentres`,
    the scatterers the echo summed and ``truth`` holds) and the truth map of their single-bounce
    returns alone; ``channels_clean`` and ``channels_noisy``: with ``radar.polarization = "full"``,
    the four channels' echoes by name ("hh", "hv", "vh", "vv"), of which the HH channel is
    ``clean`` and ``noisy`` (the primary echo); ``channels_truth`` then holds each channel's truth
    map, built like ``truth`` from that channel's amplitudes (hh is ``truth``). :func:`image`
    images the channels of ``imaging.channels``.
    """

    scene: Scene
    freqs_hz: np.ndarray
    geometry: geometry.CPIGeometry
    scatterers: target.Scatterers
    echo_inputs: target.EchoInputs
    clean: np.ndarray
    mask: np.ndarray
    noisy: np.ndarray
    noise_power: float
    truth: np.ndarray
    timings_s: dict
    warnings: list
    pass_track: tuple | None = None  # (azimuth_deg, elevation_deg, times UTC) over the whole pass, TLE scenes
    truth_dropped: int = 0  # visible scatterers outside the image window, left out of the truth map
    link: LinkBudget | None = None  # noise.snr_mode = radar_equation: the link budget
    noise_power_per_pulse: np.ndarray | None = None  # (N,) then: the noise-equivalent RCS at each pulse, m² (thermal)
    #: [motion] errors: the residual range and phase histories the observed echo carries (clean stays error-free)
    motion: MotionHistory | None = None
    #: target.amplitude = sbr: the equivalent scattering centres (the scatterers the echo summed)
    sbr: SbrCentres | None = None
    #: target.amplitude = sbr: the truth map of the centres of one bounce only (``truth`` holds them all)
    truth_single_bounce: np.ndarray | None = None
    #: radar.polarization = "full": {"hh", "hv", "vh", "vv": (M, N)} each channel's clean echo (hh is ``clean``)
    channels_clean: dict | None = None
    #: radar.polarization = "full": each channel observed with noise (hh is ``noisy``; seeds: :func:`channel_seed`)
    channels_noisy: dict | None = None
    #: radar.polarization = "full": each channel's truth map (hh is ``truth``)
    channels_truth: dict | None = None

    def __repr__(self) -> str:
        m, n = self.clean.shape
        observed = np.count_nonzero(self.mask.any(axis=0))
        noise = self.scene.noise
        how = "no noise" if noise.model == "none" else f"{noise.model} noise, power {self.noise_power:.3g}"
        return (f"<Simulation {self.scene.name!r}: {m} frequencies × {n} pulses ({observed} observed), "
                f"{self.echo_inputs.offsets_m.shape[0]} scatterers, {how}, {len(self.warnings)} warnings>")

    @property
    def snr_per_pulse_db(self) -> np.ndarray:
        """(N,) single-sample SNR of each pulse: mean |clean echo|² over its frequencies (m²)
        over its noise power (radar_equation: the thermal power, the radar equation's SNR)."""
        sig = np.mean(np.abs(self.clean.astype(np.complex128)) ** 2, axis=0)
        noise_p = self.noise_power_per_pulse if self.noise_power_per_pulse is not None else np.full(sig.size, self.noise_power)
        with np.errstate(divide="ignore"):
            return 10 * np.log10(sig / noise_p)

    def arrays(self) -> dict:
        """Every array of the simulation by the names of a run's data.npz (docs/outputs.md):
        the echoes, mask and truth, their axes, the geometry's vectors, the scatterers and, with
        a ``[motion]`` table, the residual histories."""
        g = self.geometry
        inputs = self.echo_inputs
        out = {
            "freqs_hz": self.freqs_hz, "echo_clean": self.clean, "mask": self.mask, "echo_noisy": self.noisy,
            "truth": self.truth, "range_axis_m": g.range_axis_m, "cross_range_axis_m": g.cross_range_axis_m,
            "doppler_axis_hz": g.doppler_axis_hz, "slow_time_s": g.slow_time_s, "los_m": g.los_m,
            "rotations": g.rotations, "range_unit": g.range_unit, "cross_range_unit": g.cross_range_unit,
            "range_unit_body": g.range_unit_body, "cross_range_unit_body": g.cross_range_unit_body,
            "omega_eff_rad_s": g.omega_eff_rad_s, "omega_eff_ref_rad_s": g.omega_eff_ref_rad_s,
            "scatterer_offsets_m": inputs.offsets_m, "scatterer_range_m": g.scatterer_range_m,
            "scatterer_cross_range_m": g.scatterer_cross_range_m,
        }
        if self.scatterers.normals is not None and self.sbr is None:  # SBR: the echo's scatterers are its centres
            out["scatterer_normals"] = self.scatterers.normals
        if g.los_m.shape[0] * inputs.offsets_m.shape[0] <= VISIBLE_AMPLITUDES_MAX:
            out["visible_amplitudes"] = np.asarray(inputs.effective_amplitudes(g.los_m, g.rotations))
        if self.motion is not None:
            out.update(self.motion.arrays())
        if self.sbr is not None:
            out["scatterer_bounces"] = self.sbr.bounces
            out["truth_single_bounce"] = self.truth_single_bounce
        for ch, echo in (self.channels_noisy or {}).items():
            out[f"echo_{ch}"] = echo
            out[f"echo_{ch}_clean"] = self.channels_clean[ch]
        return out

    def to_xarray(self):
        """The simulation as an ``xarray.Dataset`` with labelled dimensions and units
        (:func:`clisar.formats.labelled.simulation_dataset`; needs ``clisar[netcdf]``)."""
        from .formats.labelled import simulation_dataset

        return simulation_dataset(self, scene_to_dict(self.scene))

    @property
    def range_axis_m(self) -> np.ndarray:
        return self.geometry.range_axis_m

    @property
    def cross_range_axis_m(self) -> np.ndarray:
        return self.geometry.cross_range_axis_m


def image_cross_range_axis_m(geom: geometry.CPIGeometry) -> np.ndarray:
    """Cross-range axis (N,) of the columns of :func:`clisar.reconstruct`'s images: the
    geometry's own ``cross_range_axis_m`` (kept for code written when the two differed)."""
    return geom.cross_range_axis_m


@dataclasses.dataclass
class MethodResult:
    """One method's reconstruction and its scores.

    ``reference``: the same method on the full-aperture noise-free echo (NMSE reference).
    ``name``: the ``imaging.methods`` entry (a method, or ``<method>_<loss>``).
    ``metrics``: entropy, contrast (of |image|²), nmse_db (gain-corrected magnitudes against
    ``reference``), nmse_truth_db (the same against the truth map), tbr_db (mean target over
    mean background, target region from the truth map), runtime_s (the reconstruction's wall
    time, setup included), setup_s (kernel builds, first-launch compiles and FFT plans of both
    reconstructions), iterations, converged, lam (the λ used, or OMP's noise threshold) and
    lam_rel (it over λ_max); pd and false_alarms (:func:`detection_measures`: the CFAR's
    detections against the truth map); irw_range_m, irw_cross_range_m, pslr_db, islr_db (the
    means over the point targets of ``impulse_response``, NaN without any).
    ``impulse_response``: one dict per point target of :func:`point_targets` (the scatterer,
    its position and its :func:`clisar.impulse_response` measures; see
    :func:`impulse_measures`), empty where the target has no isolated scatterer.
    ``channel``: the channel imaged ("hh", "hv", "vh", "vv"; a single-channel scene's own).
    """

    name: str
    result: ImagingResult
    reference: ImagingResult
    metrics: dict
    impulse_response: list = dataclasses.field(default_factory=list)
    channel: str = "hh"

    def __repr__(self) -> str:
        x = self.metrics
        return (f"<MethodResult {self.name}: entropy {x['entropy']:.3f}, NMSE {x['nmse_db']:.2f} dB, "
                f"vs truth {x['nmse_truth_db']:.2f} dB, {x['iterations']} iterations, {x['runtime_s']:.3g} s>")


@dataclasses.dataclass
class RunResult:
    """What :func:`run` returns: the simulation, one :class:`MethodResult` per method, and the
    run's timings in seconds (``simulate``, ``image``, ``reference``: the part of ``image`` spent
    on the full-aperture reference solves, ``total``, and ``setup``: the part of the total spent
    building OpenCL programs, compiling kernels at their first launch and planning FFTs, which a
    warm cache makes small)."""

    simulation: Simulation
    methods: dict  # name -> MethodResult
    timings_s: dict

    def __repr__(self) -> str:
        t = self.timings_s
        return (f"<RunResult {self.simulation.scene.name!r}: methods {', '.join(self.methods)}; total "
                f"{t.get('total', math.nan):.3g} s (setup {t.get('setup', math.nan):.3g} s); "
                f"{self.simulation!r}>")


def radar_frequencies(scene: Scene) -> np.ndarray:
    """(M,) stepped frequencies f_m = carrier − B/2 + m·B/M, Hz."""
    r = scene.radar
    return r.carrier_hz - 0.5 * r.bandwidth_hz + r.bandwidth_hz * np.arange(r.n_freqs) / r.n_freqs


def _target(scene: Scene):
    t = scene.target
    if t.model == "builtin":
        body = target.Target.builtin()
    else:
        with rekeyed({"path": "target.model", "mesh": "target.model", "scale": "target.scale", "origin": "target.origin"}):
            body = target.Target.from_file(t.model, scale=t.scale, origin=t.origin)
        if not t.orientation_deg:
            from .models import drawn_pose

            if drawn_pose(body) == "body":  # as drawn, it would fly unlike the built-in model
                warnings.warn(f"target.model: {body.name!r} holds the built-in satellite in its body frame (wings "
                              "along y), and a mesh file flies as drawn (target.orientation_deg = []): its wings lie "
                              "along the orbit normal, edge-on to an overhead pass, where the built-in model flies "
                              "yawed by 90°; set target.orientation_deg = [0, 0, 90] to fly it as the built-in model "
                              "does (clisar model export writes that pose)", UserWarning, stacklevel=2)
    pose = list(t.orientation_deg) or ([0.0, 0.0, BUILTIN_YAW_DEG] if t.model == "builtin" else [0.0, 0.0, 0.0])
    if any(pose):
        body = body.rotated(body_orientation(*pose))
    return body


def _satellite(scene: Scene) -> orbit.Satellite:
    t, days = scene.target, scene.interval.max_epoch_days
    if t.tle_file:
        return orbit.Satellite.from_tle_file(t.tle_file, select=t.tle_name or None, max_epoch_days=days)
    return orbit.Satellite.from_tle(t.tle, max_epoch_days=days)


def _attitude(scene: Scene):
    t = scene.target
    if t.attitude == "spin":
        return geometry.Attitude.spin(np.deg2rad(t.spin_rate_deg_s), axis_body=tuple(t.spin_axis))
    return t.attitude


def _mask(scene: Scene, shape) -> np.ndarray:
    a = scene.aperture
    seed = scene.seed
    if a.pattern == "none":
        return np.ones(shape, bool)
    if a.pattern == "random":
        return aperture.pulse_dropout_mask(shape, a.missing_fraction, seed=seed)
    if a.pattern == "gaps":
        return aperture.gap_mask(shape, a.n_gaps, a.gap_length, seed=seed)
    return aperture.beam_switching_mask(shape, a.dwell_on, a.dwell_off, jitter=a.jitter, seed=seed)


def _mean_visible_amplitude(geom: geometry.CPIGeometry, inputs: target.EchoInputs, chunk_elements: int = 1 << 22) -> np.ndarray:
    """(K,) mean over pulses of |amplitude| once back faces are culled, a block of pulses at a
    time (the (N, K) array of a long CPI would not fit)."""
    n, k = geom.los_m.shape[0], inputs.offsets_m.shape[0]
    step = max(1, chunk_elements // max(k, 1))
    total = np.zeros(k)
    for p0 in range(0, n, step):
        p1 = min(n, p0 + step)
        block = inputs if inputs.amplitudes.ndim == 1 else dataclasses.replace(inputs, amplitudes=inputs.amplitudes[p0:p1])
        total += np.abs(block.effective_amplitudes(geom.los_m[p0:p1], geom.rotations[p0:p1])).sum(axis=0)
    return total / n


def _truth_map(geom: geometry.CPIGeometry, inputs: target.EchoInputs) -> np.ndarray:
    """Visible amplitude of each scatterer (mean over pulses) summed into its nearest cell."""
    r_axis, x_axis = geom.range_axis_m, image_cross_range_axis_m(geom)
    m, n = r_axis.size, x_axis.size
    amp = _mean_visible_amplitude(geom, inputs)
    dr = r_axis[1] - r_axis[0] if m > 1 else 1.0
    dx = x_axis[1] - x_axis[0] if n > 1 else 1.0
    rows = np.rint((geom.scatterer_range_m - r_axis[0]) / dr).astype(int)
    cols = np.rint((geom.scatterer_cross_range_m - x_axis[0]) / dx).astype(int)
    inside = (rows >= 0) & (rows < m) & (cols >= 0) & (cols < n) & (amp > 0)
    truth = np.zeros((m, n))
    np.add.at(truth, (rows[inside], cols[inside]), amp[inside])
    return truth, int(np.count_nonzero((amp > 0) & ~inside))


def _window_warnings(geom: geometry.CPIGeometry, scene: Scene) -> list:
    """Scatterers outside the unambiguous windows wrap around into the image (the DFT is
    periodic): count them per axis and say which keys widen the window."""
    out = []
    k = geom.scatterer_range_m.size
    for name, pos, axis, fix in (
            ("range", geom.scatterer_range_m, geom.range_axis_m,
             "raise radar.n_freqs (the window is radar.n_freqs × c/2B) or lower radar.bandwidth_hz"),
            ("cross-range", geom.scatterer_cross_range_m, geom.cross_range_axis_m,
             "raise radar.prf_hz (the window is λ·PRF/(2Ω); raise radar.n_pulses with it to keep the CPI)")):
        if axis.size < 2 or not np.all(np.isfinite(axis)):
            continue
        step = axis[1] - axis[0]
        lo, hi = axis[0] - step / 2, axis[-1] + step / 2
        outside = int(np.count_nonzero((pos < lo) | (pos >= hi)))
        if outside:
            out.append(f"{outside} of {k} scatterers lie outside the unambiguous {name} window [{lo:.3g}, {hi:.3g}) m "
                       f"and wrap around into the image (and are left out of the truth map): {fix}, or use a "
                       "smaller target (target.scale)")
    return out


def _pass_track(sat, site, t_ref) -> tuple | None:
    """(azimuth_deg, elevation_deg, times UTC as datetime64) over the pass containing ``t_ref``
    (every 5 s), for the sky plot."""
    span = np.timedelta64(20, "m")
    passes = orbit.find_passes(sat, site, t_ref - span, t_ref + span)
    hit = [p for p in passes if (p.rise is None or p.rise <= t_ref) and (p.set is None or p.set >= t_ref)]
    if not hit:
        return None
    p = hit[0]
    t0 = p.rise if p.rise is not None else t_ref - span
    t1 = p.set if p.set is not None else t_ref + span
    times = np.arange(t0, t1, np.timedelta64(5, "s"))
    obs = site.observe(sat, times)
    return obs.azimuth_deg, obs.elevation_deg, times


@dataclasses.dataclass
class Plan:
    """What a scene will run, made before any heavy work: its target (the mesh loaded and
    checked) and scatterers, and the :class:`~clisar.resources.Resources` it needs."""

    scene: Scene
    target: target.Target
    scatterers: target.Scatterers
    resources: resources.Resources
    target_s: float = 0.0
    warnings: list = dataclasses.field(default_factory=list)

    def lines(self) -> list:
        """A human-readable plan (``clisar run --dry-run``)."""
        sc, r = self.scene, self.scene.radar
        what = ("the scatterers are the rays' centres (target.amplitude = sbr)" if sc.target.amplitude == "sbr" else
                f"{self.scatterers.offsets_m.shape[0]} scatterers ({sc.target.scatterers}, visibility "
                f"{sc.target.visibility})")
        return [f"scene {sc.name!r}: {r.n_freqs} frequencies × {r.n_pulses} pulses ({r.precision}), "
                f"{what}, methods {', '.join(sc.imaging.methods)}",
                *self._sbr_lines(), "memory and disk:"] + self.resources.lines() + imaging_plan_lines(sc)

    def _sbr_lines(self) -> list:
        sc = self.scene
        if sc.target.amplitude != "sbr":
            return []
        est = _sbr_estimate(sc, self.target)
        band = resources.sbr_band_rays()
        return [f"shooting and bouncing rays: about {est['sbr_rays']:.3g} rays per aspect "
                f"(target.rays_per_wavelength = {sc.target.rays_per_wavelength:g}, up to {sc.target.max_bounces} "
                f"bounces), traced in bands of at most {band:.3g} rays ({band * 320 / 2**20:.0f} MiB), at one aspect "
                f"per {math.degrees(sbr_step_rad(sc)):.3g}° of the CPI's rotation (target.sbr_aspect_step_deg), "
                f"polarization {sc.radar.polarization}"]


def _scatterers(scene: Scene, body) -> target.Scatterers:
    range_res = C_M_S / (2 * scene.radar.bandwidth_hz)
    with rekeyed({"mode": "target.scatterers", "spacing_m": "target.spacing_m", "amplitude": "target.amplitude",
                  "specular_exponent": "target.specular_exponent"}):
        return _extract(scene, body, range_res)


def _extract(scene: Scene, body, range_res: float) -> target.Scatterers:
    t = scene.target
    # physical optics replaces the amplitudes per pulse once the geometry is known
    amplitude = "uniform" if t.amplitude in ("physical_optics", "sbr") else t.amplitude
    return target.extract_scatterers(
        body, t.scatterers, amplitude=amplitude, specular_exponent=t.specular_exponent, seed=scene.seed,
        **({"spacing_m": t.spacing_m} if t.spacing_m else {"range_resolution_m": range_res}))


def plan(scene: Scene, *, device=None, memory_fraction=None, check: bool = True) -> Plan:
    """Load and check the target, extract its scatterers and estimate what the run needs;
    with ``check``, raise :class:`~clisar.resources.ResourceError` when it does not fit
    (``memory_fraction`` of the available memory, default 0.8 or ``CLISAR_MEMORY_FRACTION``;
    ``device``: also its largest allocation). Fast: nothing is propagated or computed."""
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        body = _target(scene)
        extra = _sbr_estimate(scene, body) if scene.target.amplitude == "sbr" else {}  # a mesh with faces first
        scat = _scatterers(scene, body)
    caught = [str(w.message) for w in wlist] + _size_warnings(scene, body)
    res = resources.estimate(scene, scat.offsets_m.shape[0], **extra)
    if check:
        dev = get_device(device if device is not None else (scene.device or None))
        resources.check(res, device=dev, fraction=memory_fraction)
    return Plan(scene=scene, target=body, scatterers=scat, resources=res, target_s=time.perf_counter() - t0,
                warnings=caught)


def _sbr_estimate(scene: Scene, body) -> dict:
    """{sbr_rays: rays per aspect, sbr_centres: the centres' count, at most one per cube c/(8B)
    of the mesh's surface per bounce} for :func:`clisar.resources.estimate`."""
    from .sbr_scene import ray_estimate

    if getattr(body, "mesh", None) is None:
        raise SceneError("target.model: target.amplitude = sbr traces rays on a mesh with faces; this target is a "
                         "point cloud")
    t = scene.target
    rays = ray_estimate(body, C_M_S / scene.radar.carrier_hz, t.rays_per_wavelength)
    area = float(body.mesh.area)
    return {"sbr_rays": rays, "sbr_centres": int(math.ceil(area / sbr_cell_m(scene) ** 2)) * t.max_bounces}


def _size_warnings(scene: Scene, body) -> list:
    """The target's size against the range cell and the range window: a mesh in the wrong units
    is the usual cause of either."""
    r = scene.radar
    cell = C_M_S / (2 * r.bandwidth_hz)
    window = r.n_freqs * cell
    size = float(max(body.summary().extent_m))
    if size > 4 * window:  # far outside: a units mistake rather than a tight window
        return [f"target: it spans {size:.3g} m, more than the {window:.3g} m range window (radar.n_freqs × c/2B): "
                "scatterers outside the window wrap around into the image; if the mesh is in millimetres set "
                "target.scale = 0.001 (inches: 0.0254), else raise radar.n_freqs or lower radar.bandwidth_hz"]
    if size < 2 * cell:
        return [f"target: it spans {size:.3g} m, under two {cell:.3g} m range cells (c/2B): it images as a point; if "
                "the mesh is in kilometres set target.scale = 1000, else raise radar.bandwidth_hz"]
    return []


def simulate(scene: Scene, *, device: Any = None, progress: Callable[[str], None] | None = None,
             prepared: Plan | None = None) -> Simulation:
    """Geometry, scatterers, clean echo, mask, noisy echo and truth map for ``scene``.

    ``device`` overrides ``scene.device``; ``progress(stage: str)`` is called before each stage;
    ``prepared`` (from :func:`plan`) supplies the target and scatterers already made.
    """
    step = progress or (lambda stage: None)
    dev = device if device is not None else (scene.device or None)
    timings, caught = {}, []
    t0 = time.perf_counter()
    builder = get_device(dev)  # its build_s counts the programs this simulation builds
    built0 = builder.build_s
    freqs = radar_frequencies(scene)
    r = scene.radar

    step("target")
    if prepared is None:
        prepared = plan(scene, device=device, check=False)
    body, scat = prepared.target, prepared.scatterers
    caught += prepared.warnings
    t = scene.target
    timings["target"] = time.perf_counter() - t0 + prepared.target_s

    step("geometry")
    t1 = time.perf_counter()
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        track = None
        if t.orbit == "turntable":
            geom = geometry.turntable_poses(freqs, prf_hz=r.prf_hz, n_pulses=r.n_pulses,
                                            rotation_rate_rad_s=np.deg2rad(t.turntable_rate_deg_s),
                                            range_m=t.turntable_range_m, offsets_m=scat.offsets_m, warn_migration=False)
        else:
            s = scene.site
            site = orbit.Site(s.latitude_deg, s.longitude_deg, s.height_m, min_elevation_deg=s.min_elevation_deg)
            timing = ({"start_utc": scene.interval.start_utc} if scene.interval.start_utc else
                      {"search_from_utc": scene.interval.search_from_utc, "search_days": scene.interval.search_days})
            sat = _satellite(scene)
            geom = geometry.cpi_poses(sat, site, freqs, prf_hz=r.prf_hz, n_pulses=r.n_pulses,
                                      attitude=_attitude(scene), offsets_m=scat.offsets_m, warn_migration=False,
                                      **timing)
            track = _pass_track(sat, site, geom.reference_time_utc)
        history, predicted_los = (_motion_history(scene, geom, sat if t.orbit == "tle" else None)
                                  if scene.motion.active else (None, None))
    caught += [str(w.message) for w in wlist]
    # the migration warning only where a method images on the range-Doppler model, which assumes none
    caught += [m for m in [scene.imaging.migration_warning(geom)] if m]
    timings["geometry"] = time.perf_counter() - t1

    step("visibility")
    t1 = time.perf_counter()
    centres = None
    if t.amplitude == "physical_optics":
        inputs = _physical_optics_inputs(scene, scat, body, geom, dev)
    elif t.amplitude == "sbr":
        inputs, geom, centres = _sbr_inputs(scene, body, geom, dev)
    else:
        inputs = target.echo_inputs(scat, geom.los_m, geom.rotations, visibility=t.visibility, target=body)
    timings["visibility"] = time.perf_counter() - t1

    step("echo")
    t1 = time.perf_counter()
    stepped = _step_kwargs(r, geom)  # {} for instantaneous bursts

    def echoes(inp):  # (clean, tracked): the tracked echo is what the radar's range tracker leaves
        clean = echo_from_poses(freqs_hz=freqs, los_m=geom.los_m, rotations=geom.rotations, compensate=True,
                                precision=r.precision, device=dev, **stepped, **inp.kwargs())
        if not (stepped and predicted_los is not None):
            return clean, clean
        # the tracker compensates each step from the predicted orbit: within a burst only the
        # prediction's error couples range and velocity (the clean reference stays error-free)
        _, rate, accel = geometry.range_motion(predicted_los, geom.slow_time_s)
        return clean, echo_from_poses(freqs_hz=freqs, los_m=geom.los_m, rotations=geom.rotations, compensate=True,
                                      precision=r.precision, device=dev, **stepped, ref_range_rate_m_s=rate,
                                      ref_range_accel_m_s2=accel, ref_range_m=np.linalg.norm(geom.los_m, axis=1),
                                      **inp.kwargs())

    def observe(tracked, seed, level, convention):  # (noisy, noise power): the observed samples plus noise
        received = tracked if history is None else apply_motion_errors(tracked, freqs, history.residual_range_m,
                                                                       history.phase_rad)
        observed = np.where(mask, received, 0)
        if nz.model == "none":
            return observed, 0.0
        out = noise.add_noise(observed, mask=mask, model=nz.model,
                              **({"A": nz.A, "gamma": nz.gamma} if nz.model == "class_a" else {}),
                              convention=convention, seed=seed, precision=r.precision, device=dev, **level)
        return out.echo, float(out.noise_power)

    clean, tracked = echoes(inputs)
    timings["echo"] = time.perf_counter() - t1

    step("noise")
    t1 = time.perf_counter()
    mask = _mask(scene, clean.shape)
    nz = scene.noise
    budget = link_budget(scene) if nz.snr_mode == "radar_equation" else None
    per_pulse = None if budget is None else budget.noise_equivalent_rcs_m2(geom.ref_range_m)
    level = {"snr_db": nz.snr_db} if budget is None else {"noise_power": per_pulse}
    noisy, power = observe(tracked, scene.seed, level, nz.power_convention)
    timings["noise"] = time.perf_counter() - t1

    channels_clean = channels_noisy = None
    if centres is not None and centres.channels is not None:  # polarization "full": HH above, then the others
        t1 = time.perf_counter()
        channels_clean, channels_noisy = {"hh": clean}, {"hh": noisy}
        # the receiver's noise of the HH channel (its total power per sample, or the link budget's)
        level = {"noise_power": power} if budget is None else level
        convention = "total" if budget is None else nz.power_convention
        for name in FULL_CHANNELS[1:]:
            ch_clean, ch_tracked = echoes(dataclasses.replace(inputs, amplitudes=centres.channels[name]))
            ch = name.lower()
            channels_clean[ch] = ch_clean
            channels_noisy[ch] = observe(ch_tracked, channel_seed(scene.seed, name), level, convention)[0]
        timings["channels"] = time.perf_counter() - t1

    truth, dropped = _truth_map(geom, inputs)
    channels_truth = None
    if channels_clean is not None:
        channels_truth = {"hh": truth} | {name.lower(): _truth_map(geom, dataclasses.replace(
            inputs, amplitudes=centres.channels[name]))[0] for name in FULL_CHANNELS[1:]}
    single = None
    if centres is not None:  # the SBR centres' single-bounce returns alone: physical optics with shadowing
        single = _truth_map(geom, dataclasses.replace(inputs, amplitudes=inputs.amplitudes * (centres.bounces == 1)))[0]
    caught += _window_warnings(geom, scene)
    timings["simulate"] = time.perf_counter() - t0
    timings["setup"] = builder.build_s - built0  # OpenCL program builds (echo, noise, optics)
    return Simulation(scene=scene, freqs_hz=freqs, geometry=geom, scatterers=scat, echo_inputs=inputs,
                      clean=clean, mask=mask, noisy=noisy, noise_power=power, truth=truth,
                      timings_s=timings, warnings=caught, pass_track=track, truth_dropped=dropped,
                      link=budget, noise_power_per_pulse=per_pulse, motion=history, sbr=centres,
                      truth_single_bounce=single, channels_clean=channels_clean, channels_noisy=channels_noisy,
                      channels_truth=channels_truth)


def channel_seed(seed: int, channel: str) -> int:
    """The noise seed of one channel of ``radar.polarization = "full"``: the scene's ``seed`` for
    HH (so echo_hh is echo_noisy), and for HV, VH, VV (the 1st, 2nd, 3rd after it in
    :data:`clisar.sbr_scene.FULL_CHANNELS`) the first 32-bit word of
    ``numpy.random.SeedSequence([seed, i])``: independent streams, fixed by the scene's seed."""
    i = FULL_CHANNELS.index(channel)
    return int(seed) if i == 0 else int(np.random.SeedSequence([int(seed), i]).generate_state(1, np.uint32)[0])


def _step_kwargs(r, geom: geometry.CPIGeometry) -> dict:
    """``radar.step_timing = "stepped"``: the step interval and the poses' derivatives over a
    burst for :func:`clisar.echo_from_poses` (the tracker compensating with the true motion, the
    TLE's; a [motion] prediction replaces its reference range rate); {} for instantaneous bursts."""
    if r.step_timing != "stepped":
        return {}
    step = r.step_interval_s or 1.0 / (r.prf_hz * r.n_freqs)
    return dict(step_interval_s=step, **geom.pose_rates().echo_kwargs())


def _motion_history(scene: Scene, geom: geometry.CPIGeometry, sat) -> tuple[MotionHistory, np.ndarray | None]:
    """The [motion] table's residual histories over the CPI, after checking that the target's
    reference point stays inside the range window (the error named by its key otherwise), and
    the predicted orbit's lines of sight (N, 3) where the table predicts one (else None)."""
    mo = scene.motion
    errors = mo.errors()
    plos = None
    if errors.state_perturbed or errors.predicted_tle:
        states = sat.propagate_jd(geom.jd, geom.fr, check_epoch=False)
        pos, vel = states.position_km * 1e3, states.velocity_km_s * 1e3
        if errors.predicted_tle:
            pred = orbit.Satellite.from_tle(errors.predicted_tle, warn_epoch_days=1e9, max_epoch_days=1e9)
            plos = motion.predicted_tle_los_m(geom, pos, pred)
        else:
            plos = motion.state_perturbation_los_m(geom, pos, vel, errors)
    hist = motion.motion_history(geom, errors, seed=scene.seed, predicted_los_m=plos)
    half = 0.5 * geom.range_pixel_m * geom.freqs_hz.size
    worst = float(np.abs(hist.residual_range_m).max())
    if worst > half:
        parts = {("motion.predicted_tle_file" if mo.predicted_tle_file else "motion.predicted_tle")
                 if errors.predicted_tle else "motion.along_track_error_m": hist.prediction_range_m,
                 "motion.range_jitter_m": hist.jitter_range_m, "motion.range_drift_m": hist.drift_range_m}
        key = max(parts, key=lambda k: float(np.abs(parts[k]).max()))
        if key == "motion.along_track_error_m":
            key = "motion.along_track_error_m (with radial_error_m, cross_track_error_m, velocity_error_m_s)"
        raise SceneError(f"{key}: the residual range reaches {worst:.3g} m during the CPI, so the target's reference "
                         f"point leaves the range window (±{half:.3g} m, radar.n_freqs × c/2B); expected errors that "
                         f"keep it inside, or a wider window (more frequencies)")
    return hist, plos


def link_budget(scene: Scene) -> LinkBudget:
    """The scene's link budget (:meth:`clisar.link.LinkBudget.from_radar`)."""
    return LinkBudget.from_radar(scene.radar)


def _physical_optics_inputs(scene: Scene, scat, body, geom, dev) -> target.EchoInputs:
    """Per-pulse PO amplitudes of the facets at the band centre (:mod:`clisar.optics`), times the
    occlusion mask when ``visibility = "occlusion"`` (PO culls back faces itself)."""
    r, t = scene.radar, scene.target
    los_body = np.einsum("nji,nj->ni", geom.rotations, geom.los_m)  # the line of sight in body axes
    amps = optics.facet_amplitudes(body, scat.face_index, los_body, C_M_S / r.carrier_hz, device=dev,
                                   precision=r.precision)
    visibility = "physical_optics"
    if t.visibility == "occlusion":
        ones = dataclasses.replace(scat, amplitudes=np.ones(scat.offsets_m.shape[0]), specular_exponent=None,
                                   amplitude_model="uniform")
        shadow = target.echo_inputs(ones, geom.los_m, geom.rotations, visibility="occlusion", target=body)
        amps = amps * np.asarray(shadow.amplitudes)
        visibility = "physical_optics+occlusion"
    return target.EchoInputs(offsets_m=scat.offsets_m, amplitudes=amps, normals=None, specular_exponent=None,
                             visibility=visibility)


def scene_horizontal_body(scene: Scene, geom: geometry.CPIGeometry) -> np.ndarray:
    """(N, 3) the scene's H at each pulse in body axes: ĥ = (û × d̂)/|û × d̂| with d̂ the direction
    towards the radar and û the site's zenith (the WGS84 normal, TEME at each pulse), or the
    turntable's rotation axis z; where d̂ is along û (the zenith) the tracer's own body H."""
    los = geom.los_m
    d = -los / np.linalg.norm(los, axis=1, keepdims=True)
    if scene.target.orbit == "turntable":
        up = np.tile([0.0, 0.0, 1.0], (d.shape[0], 1))
    else:
        s = scene.site
        site = orbit.Site(s.latitude_deg, s.longitude_deg, s.height_m)
        up = orbit.itrs_to_teme(geom.jd, geom.fr, np.tile(site.enu_matrix[2], (d.shape[0], 1)))
    h = np.cross(up, d)
    norm = np.linalg.norm(h, axis=1)
    d_body = np.einsum("nji,nj->ni", geom.rotations, d)
    h_body = np.einsum("nji,nj->ni", geom.rotations, h / np.where(norm > 1e-9, norm, 1.0)[:, None])
    from .sbr import hv_basis

    return np.where((norm > 1e-9)[:, None], h_body, hv_basis(d_body)[0])


def sbr_cell_m(scene: Scene) -> float:
    """The cube of the SBR centres: an eighth of the range resolution, c/(8B)."""
    return C_M_S / (8 * scene.radar.bandwidth_hz)


def sbr_step_rad(scene: Scene) -> float:
    """``target.sbr_aspect_step_deg``, or (0) the step that keeps the interpolation within 1 %."""
    from .sbr_scene import aspect_step_rad

    if scene.target.sbr_aspect_step_deg:
        return math.radians(scene.target.sbr_aspect_step_deg)
    return aspect_step_rad(C_M_S / scene.radar.carrier_hz, sbr_cell_m(scene))


def _sbr_inputs(scene: Scene, body, geom, dev) -> tuple:
    """(inputs, geometry, centres): the SBR centres of the CPI (:mod:`clisar.sbr_scene`) as the
    echo engine's scatterers, per-pulse complex amplitudes at the band centre, and the geometry
    with their projections (truth map, windows)."""
    from .sbr_scene import sbr_centres

    r, t = scene.radar, scene.target
    d_body = np.einsum("nji,nj->ni", geom.rotations, -geom.los_m)
    device = get_device(dev)
    with rekeyed({"target": "target.model", "polarization": "radar.polarization"}):
        centres = sbr_centres(body, d_body, scene_horizontal_body(scene, geom), r.carrier_hz,
                              polarization=r.polarization, cell_m=sbr_cell_m(scene), step_rad=sbr_step_rad(scene),
                              max_bounces=t.max_bounces, rays_per_wavelength=t.rays_per_wavelength,
                              band_rays=resources.sbr_band_rays(), device=device,
                              precision="double" if device.fp64 else "single")
    if centres.offsets_m.shape[0] == 0:
        raise SceneError("target.model: no ray hits the target during the CPI (target.amplitude = sbr); expected a "
                         "target in view of the radar")
    rng, cross = geom.project(centres.offsets_m)
    geom = dataclasses.replace(geom, scatterer_range_m=rng, scatterer_cross_range_m=cross,
                               migration=geom.predict_migration(centres.offsets_m, warn=False))
    inputs = target.EchoInputs(offsets_m=centres.offsets_m, amplitudes=centres.amplitudes, normals=None,
                               specular_exponent=None, visibility="sbr", n_aspects=int(centres.nodes.size))
    return inputs, geom, centres


def _nmse_db(img, reference) -> float:
    """Gain-corrected magnitude NMSE in dB; NaN against an all-zero reference (a λ at or above
    λ_max zeroes the full-aperture image; a target outside the window leaves the truth map empty)."""
    if not np.any(reference):
        return float("nan")
    return metrics.nmse(img, reference, db=True, magnitude=True, gain_correct=True)


def score(image: np.ndarray, *, reference: np.ndarray | None = None, truth: np.ndarray | None = None,
          registered: bool = False) -> dict:
    """The image measures of a run's report, one definition for the pipeline and ``clisar
    reconstruct``: entropy and contrast of |image|², nmse_db (gain-corrected magnitudes against
    ``reference``, the same method on the full-aperture noise-free echo), nmse_truth_db (the
    same against the truth map ``truth``), tbr_db (target over background, target cells from
    ``truth``). A measure without its reference (None or all zero) is NaN. Arrays (P, Q).

    ``registered``: first move the image to a fraction of a cell onto ``reference``
    (:func:`clisar.imaging.autofocus.register`). The pipeline sets it for every image of a run
    that estimates motion, and for none of another run's (see docs/numerics.md, "Scoring")."""
    if registered and reference is not None and np.any(reference):
        image = _registered(image, reference)
    truth_ok = truth is not None and np.any(truth)
    return {
        "entropy": metrics.entropy(image),
        "contrast": metrics.contrast(image),
        "nmse_db": _nmse_db(image, reference) if reference is not None else float("nan"),
        "nmse_truth_db": _nmse_db(image, truth) if truth is not None else float("nan"),
        "tbr_db": metrics.tbr(image, truth=truth) if truth_ok and not np.all(truth) else float("nan"),
    }


def _registered(image: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``image`` moved onto ``reference`` (:func:`clisar.imaging.autofocus.register`)."""
    from .imaging.autofocus import register

    return register(image, reference).astype(np.asarray(image).dtype)


def detection_measures(image: np.ndarray, truth: np.ndarray, imaging) -> dict:
    """pd and false_alarms of ``image`` (P, Q) against the truth map ``truth``: the cell-averaging
    CFAR of :func:`clisar.cfar_detect` with the scene's ``imaging.cfar_pfa``, ``cfar_guard`` and
    ``cfar_train`` (``imaging``: an :class:`~clisar.scene.ImagingSpec`; edges truncated),
    scored by :func:`clisar.detection_scores` (one cell of association radius)."""
    found = detection.cfar_detect(image, imaging.cfar_pfa, guard=imaging.cfar_guard, train=imaging.cfar_train)
    scores = detection.detection_scores(found, truth)
    return {"pd": scores.pd, "false_alarms": scores.false_alarms}


#: a truth scatterer is a point target for the impulse-response measures when no other visible
#: scatterer lies within this many cells of it in range and in cross-range (so the ±
#: IMPULSE_EXTENT_CELLS patch it is read on holds no other main lobe)
ISOLATION_CELLS = 8
#: at most this many point targets are measured, the strongest isolated scatterers
MAX_POINT_TARGETS = 5
#: half-width in cells of the patch each impulse response is read on (sidelobes within it)
IMPULSE_EXTENT_CELLS = 4


@dataclasses.dataclass(frozen=True)
class PointTarget:
    """A truth scatterer measured as a point target: ``scatterer`` its index (into the
    simulation's scatterers and ``geometry.scatterer_range_m``), its projected position and its
    mean visible amplitude."""

    scatterer: int
    range_m: float
    cross_range_m: float
    amplitude: float


def point_targets(sim: Simulation) -> list:
    """The truth scatterers a run measures as point targets (:class:`PointTarget`, strongest
    first): visible (mean visible amplitude > 0), projected inside the image window, with no other
    visible scatterer within :data:`ISOLATION_CELLS` cells in range and in cross-range (pixel
    spacings), at most :data:`MAX_POINT_TARGETS`. An extended target (contours sampled at half a
    cell) has none; a few separated points, on a turntable or an orbit, are each one."""
    g = sim.geometry
    amp = _mean_visible_amplitude(g, sim.echo_inputs)
    seen = np.flatnonzero(amp > 0)
    if seen.size == 0 or g.range_axis_m.size < 2 or g.cross_range_axis_m.size < 2:
        return []
    cells = np.column_stack([g.scatterer_range_m[seen] / g.range_pixel_m,
                             g.scatterer_cross_range_m[seen] / g.cross_range_pixel_m])
    if seen.size == 1:
        nearest = np.array([np.inf])
    else:
        from scipy.spatial import cKDTree

        nearest = cKDTree(cells).query(cells, k=2, p=np.inf)[0][:, 1]
    r_lo, r_hi = g.range_axis_m[0] - g.range_pixel_m / 2, g.range_axis_m[-1] + g.range_pixel_m / 2
    x_lo, x_hi = g.cross_range_axis_m[0] - g.cross_range_pixel_m / 2, g.cross_range_axis_m[-1] + g.cross_range_pixel_m / 2
    r, x = g.scatterer_range_m[seen], g.scatterer_cross_range_m[seen]
    ok = (nearest > ISOLATION_CELLS) & (r >= r_lo) & (r < r_hi) & (x >= x_lo) & (x < x_hi)
    picked = seen[ok][np.argsort(-amp[seen[ok]], kind="stable")][:MAX_POINT_TARGETS]
    return [PointTarget(scatterer=int(k), range_m=float(g.scatterer_range_m[k]),
                        cross_range_m=float(g.scatterer_cross_range_m[k]), amplitude=float(amp[k])) for k in picked]


#: the keys of each point target's entry in ``MethodResult.impulse_response``, after its
#: scatterer and position (docs/outputs.md)
IMPULSE_KEYS = ("irw_range_m", "irw_cross_range_m", "irw_range_ratio", "irw_cross_range_ratio", "pslr_range_db",
                "pslr_cross_range_db", "pslr_2d_db", "islr_range_db", "islr_cross_range_db", "islr_2d_db",
                "position_error_range_m", "position_error_cross_range_m")


def impulse_measures(image: np.ndarray, geom: geometry.CPIGeometry, targets: list) -> list:
    """One dict per :class:`PointTarget` of ``targets``: ``scatterer``, ``range_m``,
    ``cross_range_m`` and the :func:`clisar.impulse_response` measures of ``image`` there (on a
    ±:data:`IMPULSE_EXTENT_CELLS` patch): IRW in metres and over the nominal resolution (c/2B in
    range, λ/2Δθ in cross-range; 0.886 unweighted), PSLR and ISLR of the range cut, the
    cross-range cut and the 2-D patch (dB), and the peak's position error (m); NaN where the
    image holds nothing there."""
    out = []
    for t in targets:
        entry = {"scatterer": t.scatterer, "range_m": t.range_m, "cross_range_m": t.cross_range_m}
        try:
            with np.errstate(divide="ignore", invalid="ignore"):
                ir = metrics.impulse_response(image, geom.range_axis_m, geom.cross_range_axis_m,
                                              (t.range_m, t.cross_range_m), extent_cells=IMPULSE_EXTENT_CELLS)
        except (ValueError, ZeroDivisionError):
            ir = None
        if ir is None or not ir.peak > 0:
            out.append(entry | dict.fromkeys(IMPULSE_KEYS, math.nan))
            continue
        out.append(entry | {
            "irw_range_m": ir.irw_range_m, "irw_cross_range_m": ir.irw_cross_range_m,
            "irw_range_ratio": ir.irw_range_m / geom.range_resolution_m,
            "irw_cross_range_ratio": ir.irw_cross_range_m / geom.cross_range_resolution_m,
            "pslr_range_db": ir.pslr_range_db, "pslr_cross_range_db": ir.pslr_cross_range_db,
            "pslr_2d_db": ir.pslr_2d_db, "islr_range_db": ir.islr_range_db,
            "islr_cross_range_db": ir.islr_cross_range_db, "islr_2d_db": ir.islr_2d_db,
            "position_error_range_m": ir.position_error_m[0], "position_error_cross_range_m": ir.position_error_m[1]})
    return out


def _finite_mean(values) -> float:
    a = np.array([v for v in values if math.isfinite(v)], float)
    return float(a.mean()) if a.size else math.nan


def _impulse_means(entries: list) -> dict:
    """The sweep-friendly summary of :func:`impulse_measures`: IRWs, 2-D PSLR and 2-D ISLR,
    each the mean over the point targets where finite (NaN without any)."""
    return {"irw_range_m": _finite_mean(e["irw_range_m"] for e in entries),
            "irw_cross_range_m": _finite_mean(e["irw_cross_range_m"] for e in entries),
            "pslr_db": _finite_mean(e["pslr_2d_db"] for e in entries),
            "islr_db": _finite_mean(e["islr_2d_db"] for e in entries)}


def _scored_image(res: ImagingResult, ref: ImagingResult, registered: bool) -> np.ndarray:
    """The image a method's row reads its measures from: ``res.image``, registered onto the
    reference where ``registered`` (and the reference holds anything)."""
    return _registered(res.image, ref.image) if registered and np.any(ref.image) else res.image


def _scores(res: ImagingResult, ref: ImagingResult, truth: np.ndarray, image: np.ndarray) -> dict:
    """The row of ``res``: :func:`score` of ``image`` (:func:`_scored_image`) and the run's numbers."""
    out = {
        **score(image, reference=ref.image, truth=truth),
        "runtime_s": res.runtime_s,
        # what the method paid for kernel builds, first-launch compiles and FFT plans in this
        # run (both its reconstructions): large on a cold cache, near zero once warm
        "setup_s": res.setup_s + ref.setup_s,
        "iterations": int(res.iterations),
        "converged": bool(res.converged),
        "lam": float(res.lam),
        "lam_rel": float(res.lam_rel),
    }
    return out


def image(sim: Simulation, methods: Iterable[str] | None = None, *, device: Any = None,
          progress: Callable[[str], None] | None = None) -> dict[str, MethodResult]:
    """Reconstruct ``sim.noisy`` with each method and score it, and so each other channel of
    ``imaging.channels`` (radar.polarization = "full").

    ``methods``: ``imaging.methods`` entries (default: the scene's). Returns {name: MethodResult},
    the primary channel's under the method's label, another channel's as ``<label>_<channel>``
    (scored against the same method on that channel's clean echo and that channel's truth map).
    ``progress`` gets "reference solves" (every method's full-aperture reference, first), then
    "imaging <name>" per result. The solves go through :func:`image_many`: the channels imaged
    with identical settings are solved as one batch.
    """
    return image_many([sim], methods, device=device, progress=progress)[0]


#: the settings of the motion estimation: a method with any of them keeps an uncorrected solve
_ESTIMATION_KEYS = ("autofocus", "range_alignment")


def _same(a, b) -> bool:
    """Equality of two settings values or axes (arrays compared element by element)."""
    if a is b:
        return True
    if isinstance(a, dict) or isinstance(b, dict):
        return (isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys()
                and all(_same(a[k], b[k]) for k in a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if a is None or b is None:
            return False
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b))
    try:
        return type(a) is type(b) and bool(a == b)
    except (TypeError, ValueError):
        return False


def _same_axes(g1: geometry.CPIGeometry, g2: geometry.CPIGeometry) -> bool:
    """The axes an imaging plan takes from ``geometry=`` are equal for both geometries."""
    return g1 is g2 or all(_same(getattr(g1, k, None), getattr(g2, k, None))
                           for k in ("range_axis_m", "cross_range_axis_m", "doppler_axis_hz"))


class _Problem:
    """One solve of :func:`image_many`: sim ``s``, result ``name``, data, mask, NMSE truth."""

    __slots__ = ("s", "name", "data", "mask", "truth", "result")

    def __init__(self, s, name, data, mask, truth=None):
        self.s, self.name, self.data, self.mask, self.truth, self.result = s, name, data, mask, truth, None


def _grouped_problems(items, sims) -> list:
    """``items`` ((settings, device, stackable, problem) in order) grouped into the batches one
    plan solves: equal settings, device, data shape and dtype, NMSE truth given or not, and equal
    geometry axes. A problem not ``stackable`` is solved alone (with its own sim's geometry)."""
    groups: list = []  # [settings, device, [problems]]
    open_groups: list = []  # the groups of stackable problems
    for settings, dev, stackable, p in items:
        if stackable:
            for g in open_groups:
                q = g[2][0]
                if (_same(g[0], settings) and (g[1] is dev or _same(g[1], dev))
                        and q.data.shape == p.data.shape and q.data.dtype == p.data.dtype
                        and (q.truth is None) == (p.truth is None)
                        and _same_axes(sims[q.s].geometry, sims[p.s].geometry)):
                    g[2].append(p)
                    break
            else:
                groups.append([settings, dev, [p]])
                open_groups.append(groups[-1])
        else:
            groups.append([settings, dev, [p]])
    return groups


def _formation(settings: dict, dev, geom: geometry.CPIGeometry) -> str:
    """The formation a reconstruct call with ``settings`` on data of ``geom`` images on ("auto"
    resolved by the geometry's migration)."""
    from .imaging.calls import checked_call

    return checked_call(**{"precision": None, **settings}, device=dev, geometry=geom).formation


def _solve_group(settings: dict, dev, problems: list, sims) -> None:
    """Solve one group of :func:`_grouped_problems` through one :class:`clisar.ImagingPlan` (the
    geometry of the first problem's sim, whose axes every problem of the group shares): one
    problem as a single solve, more as a batch. Sets each problem's ``result``."""
    from .imaging import ImagingPlan

    first = problems[0]
    options = {"precision": None, **settings}  # reconstruct's default: the precision of the data
    plan = ImagingPlan(first.data.shape, device=dev, geometry=sims[first.s].geometry, **options)
    if len(problems) == 1:
        first.result = plan.solve(first.data, first.mask, truth=first.truth)
        return
    truth = None if first.truth is None else np.stack([p.truth for p in problems])
    masks = np.stack([p.mask for p in problems])
    results = plan.solve(np.stack([p.data for p in problems]), masks, truth=truth)
    for p, res in zip(problems, results):
        p.result = res


def image_many(sims: Iterable[Simulation], methods: Iterable[str] | None = None, *, device: Any = None,
               progress: Callable[[str], None] | None = None) -> list[dict[str, MethodResult]]:
    """:func:`image` of several simulations at once: one {name: MethodResult} per simulation,
    each exactly what :func:`image` of it alone returns (times aside).

    The solves are batched (:class:`clisar.ImagingPlan`): the full-aperture reference solves of
    every simulation and channel with identical settings (method, loss, λ, ... and device), data
    of the same shape and dtype and the same geometry axes (range, cross-range and Doppler) are
    one ``plan.solve``, and so are the main solves on the noisy echoes. A method on the polar or
    exact model (``imaging.formation`` other than "rd": the geometry of each simulation matters)
    and a method that estimates motion (autofocus, range alignment; its uncorrected solve too)
    are solved simulation by simulation. ``progress`` gets "reference solves" once, then
    "imaging <name>" per result (of the first simulation that has it, then the next).
    """
    sims = list(sims)
    step = progress or (lambda stage: None)
    # per sim: the labels, the device and the jobs (name, label, channel, noisy, clean, truth map)
    runs = []
    for sim in sims:
        scene = sim.scene
        labels = list(methods) if methods is not None else list(scene.imaging.methods)
        dev = device if device is not None else (scene.device or None)
        jobs = []
        for ch in _imaged_channels(sim):
            if sim.channels_noisy is None or ch == "hh":  # the primary echo: the methods' own names
                jobs += [(label, label, ch, sim.noisy, sim.clean, sim.truth) for label in labels]
            else:
                jobs += [(f"{label}_{ch}", label, ch, sim.channels_noisy[ch], sim.channels_clean[ch],
                          sim.channels_truth[ch]) for label in labels]
        runs.append((dev, jobs))

    def plain_of(settings):
        return {k: v for k, v in settings.items() if k not in _ESTIMATION_KEYS}

    def rd(settings, dev, sim):  # the range-Doppler model: the plan takes only the axes from the geometry
        return settings.get("formation", "rd") == "rd" or _formation(settings, dev, sim.geometry) == "rd"

    # their own stage: each method's full-aperture noise-free image (the NMSE reference)
    refs: list = [{} for _ in sims]
    items = []
    for s, (sim, (dev, jobs)) in enumerate(zip(sims, runs)):
        full = np.ones(sim.mask.shape, bool)
        for name, label, _, _, clean, _ in jobs:
            p = _Problem(s, name, clean, full)
            refs[s][name] = p
            plain = plain_of(sim.scene.imaging.settings(label))
            items.append((plain, dev, rd(plain, dev, sim), p))
    if items:
        step("reference solves")
    for settings, dev, problems in _grouped_problems(items, sims):
        _solve_group(settings, dev, problems, sims)
    refs = [{name: p.result for name, p in r.items()} for r in refs]

    # the main solves, with the reference as "truth": the history then holds the relative error
    # per iteration
    mains: list = [{} for _ in sims]
    items = []
    for s, (sim, (dev, jobs)) in enumerate(zip(sims, runs)):
        for name, label, _, echo, _, _ in jobs:
            ref = refs[s][name]
            p = _Problem(s, name, echo, sim.mask, ref.image if np.any(ref.image) else None)
            mains[s][name] = p
            settings = sim.scene.imaging.settings(label)
            estimating = len(plain_of(settings)) != len(settings)
            items.append((settings, dev, not estimating and rd(settings, dev, sim), p))
    groups = _grouped_problems(items, sims)
    group_of = {id(p): g for g in groups for p in g[2]}

    out = []
    for s, (sim, (dev, jobs)) in enumerate(zip(sims, runs)):
        scene = sim.scene
        targets = point_targets(sim) if jobs else []
        results = {}
        for name, label, channel, echo, _, truth in jobs:
            settings = scene.imaging.settings(label)
            step(f"imaging {name}")
            p = mains[s][name]
            if p.result is None:  # its group is solved now, with its first problem
                _solve_group(*group_of[id(p)], sims)
            res, ref = p.result, refs[s][name]
            plain = plain_of(settings)
            # one scoring rule: where motion is estimated the image is known up to a shift (a phase
            # up to a linear term, a range up to a constant), so every image this method's row
            # compares, the uncorrected one too, is registered to the reference; otherwise none is
            estimating = len(plain) != len(settings)
            img = _scored_image(res, ref, estimating)
            scores = _scores(res, ref, truth, img)
            # the detection and impulse-response measures, on the image the other scores read
            scores.update(detection_measures(img, truth, scene.imaging))
            responses = impulse_measures(img, sim.geometry, targets)
            scores.update(_impulse_means(responses))
            if estimating:  # the same method without the estimation, and the estimate's error
                unc = reconstruct(echo, sim.mask, device=dev, **plain, geometry=sim.geometry)
                raw = _scores(unc, ref, truth, _scored_image(unc, ref, True))
                scores.update({f"{k}_uncorrected": raw[k] for k in ("entropy", "contrast", "nmse_db", "nmse_truth_db")})
                scores["phase_error_rms_rad"] = _phase_error(res, sim)
            results[name] = MethodResult(name=name, result=res, reference=ref, metrics=scores,
                                         impulse_response=responses, channel=channel)
        out.append(results)
    return out


def _memory_settings(settings: dict) -> dict:
    """A method's settings as a plan for its memory estimate takes them without a geometry (the
    range-Doppler grid of the data: polar and exact-model keys left out)."""
    return {k: v for k, v in settings.items() if k != "formation" and not k.startswith("backprojection")}


def imaging_plan_bytes(scene: Scene, runs: int = 1) -> dict:
    """{label: (bytes, batch bytes)} for each ``imaging.methods`` entry: the device memory of its
    :class:`clisar.ImagingPlan` (:meth:`~clisar.ImagingPlan.memory_bytes`) for one problem, and
    for the batch of ``runs`` runs of the scene (each images every channel of
    ``imaging.channels``: that many problems a run). A method whose plan cannot be set up
    without the data is left out."""
    from .errors import ClisarError
    from .imaging import ImagingPlan

    shape = (scene.radar.n_freqs, scene.radar.n_pulses)
    precision = "double" if scene.radar.precision == "double" else "single"
    per_run = len(scene.imaging.channels) if scene.radar.polarization == "full" else 1
    out = {}
    for label in scene.imaging.methods:
        try:
            settings = {"precision": precision, **_memory_settings(scene.imaging.settings(label))}
            p = ImagingPlan(shape, **settings)
            out[label] = (int(p.memory_bytes(1)), int(p.memory_bytes(max(1, runs) * per_run)))
        except ClisarError:
            continue
    return out


def imaging_plan_lines(scene: Scene, runs: int = 1, *, what: str | None = None) -> list:
    """The dry run's lines of :func:`imaging_plan_bytes`: per method, one problem's device memory
    and that of the batch (``what`` names it; default one run's channels)."""
    sizes = imaging_plan_bytes(scene, runs)
    if not sizes:
        return []
    per_run = len(scene.imaging.channels) if scene.radar.polarization == "full" else 1
    if what is None:
        what = f"{per_run} channels of a run" if per_run > 1 else "one run"
    width = max(len(k) for k in sizes)
    batch = max(1, runs) * per_run
    if batch == 1:
        return ["imaging plans (device memory per method, one problem):"] + [
            f"  {k:<{width}}  {resources.size_text(one):>10}" for k, (one, _) in sizes.items()]
    out = [f"imaging plans (device memory per method: one problem; the batch of {what}):"]
    out += [f"  {k:<{width}}  {resources.size_text(one):>10}   (batch of {batch}: {resources.size_text(b)})"
            for k, (one, b) in sizes.items()]
    return out


def _primary_channel(scene: Scene) -> str:
    """The channel of the primary echo (``clean``, ``noisy``): HH with polarization "full"."""
    pol = scene.radar.polarization
    return "hh" if pol == "full" else pol.lower()


def _imaged_channels(sim: Simulation) -> list:
    """The channels :func:`image` images: ``imaging.channels``; a single-channel scene's own channel
    (its default ["hh"] stands for it)."""
    if sim.channels_noisy is None:
        return [_primary_channel(sim.scene)]
    return list(sim.scene.imaging.channels)


def residual_phase_truth(res: ImagingResult, sim: Simulation) -> np.ndarray | None:
    """(N,) the per-pulse phase the autofocus of ``res`` had to find: the phase errors plus the
    carrier phase −4π·f_0·Δr_n/c of the whole residual range (f_0 the lowest frequency), without
    constant and linear terms. Range alignment does not change it: its envelope correction
    exp(+j2π·m·s_n/M) is zero at m = 0, f_0, so the carrier there is left to the autofocus
    whatever the range estimate (docs/numerics.md §8.2)."""
    from .imaging.autofocus import detrend_phase

    if sim.motion is None or res.phase_estimate_rad is None:
        return None
    dr = sim.motion.residual_range_m
    truth = sim.motion.phase_rad - 4 * np.pi * sim.freqs_hz[0] * np.nan_to_num(dr) / C_M_S
    return detrend_phase(np.unwrap(truth), np.ones(truth.size, bool))


def _phase_error(res: ImagingResult, sim: Simulation) -> float:
    """RMS over the estimated pulses of (estimate − truth), constant and linear terms removed."""
    truth = residual_phase_truth(res, sim)
    if truth is None:
        return float("nan")
    from .imaging.autofocus import phase_difference

    e = phase_difference(res.phase_estimate_rad, truth)
    ok = np.isfinite(e)
    return float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")


def run(scene: Scene, *, device: Any = None, progress: Callable[[str], None] | None = None,
        prepared: Plan | None = None) -> RunResult:
    """:func:`simulate` then :func:`image`; without ``prepared``, :func:`plan` first checks that
    the scene fits this machine."""
    t0 = time.perf_counter()
    if prepared is None:
        prepared = plan(scene, device=device)
    sim = simulate(scene, device=device, progress=progress, prepared=prepared)
    t1 = time.perf_counter()
    methods = image(sim, device=device, progress=progress)
    t2 = time.perf_counter()
    setup = sim.timings_s.get("setup", 0.0) + sum(m.metrics["setup_s"] for m in methods.values())
    reference = sum(m.reference.runtime_s for m in methods.values())  # within "image"
    return RunResult(simulation=sim, methods=methods, timings_s={"simulate": t1 - t0, "image": t2 - t1,
                                                                 "reference": reference, "total": t2 - t0, "setup": setup})
