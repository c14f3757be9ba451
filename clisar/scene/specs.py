"""The scene dataclasses: one frozen dataclass per TOML table, each field with its default, its
documentation and its admissible values (choices, bounds), which :mod:`clisar.scene.validation`
checks and ``scripts/scene_doc.py`` writes into docs/scene.md.

Also here: the imaging-method labels the ``[imaging]`` table takes, :data:`DEFAULT_SCENE`, and
the conversion between nested dictionaries and a :class:`Scene` (:func:`scene_from_dict`,
:func:`scene_to_dict`), which sits beside the classes because :meth:`Scene.replace` goes through
it; the value and cross-field checks it applies are :mod:`clisar.scene.validation`'s.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..data import DEFAULT_SEARCH_START_UTC, DEFAULT_SITE, ISS_TLE
from ..errors import SceneError
from ..formats import DEFAULT_FORMATS, FORMATS
from ..imaging import methods as _methods
from ..link import MAX_DUTY_CYCLE
from .validation import build_spec, cross_checks

__all__ = ["Scene", "SiteSpec", "RadarSpec", "TargetSpec", "IntervalSpec", "ApertureSpec", "NoiseSpec", "MotionSpec",
           "ImagingSpec", "MethodSpec", "OutputSpec", "DEFAULT_SCENE", "scene_from_dict", "scene_to_dict",
           "IMAGING_METHODS", "METHOD_LABELS", "LAM_RULES", "method_label"]

#: the built-in imaging methods (the registry of :mod:`clisar.imaging.methods` holds plug-ins too)
IMAGING_METHODS = _methods.method_names(plugins=False)
#: ``imaging.methods`` entries of the built-in methods: a method, or ``<method>_<loss>`` for a
#: robust-loss variant that takes the method's settings with that loss (so "iadmm" and
#: "iadmm_lad" can run side by side); :func:`clisar.imaging.methods.labels` adds the plug-ins'
METHOD_LABELS = _methods.labels(plugins=False)
LAM_RULES = ("auto", "min_entropy")
method_label = _methods.method_label


def _method_labels() -> tuple:
    """The choices of ``imaging.methods`` as documented (the built-in methods; entries are
    checked against the registry, plug-ins included)."""
    return _methods.labels(plugins=False)


def _f(default, doc, *, choices=None, lo=None, hi=None, lo_open=False):
    if isinstance(default, list):  # scene objects are immutable: lists are held as tuples
        default = tuple(default)
    return dataclasses.field(default=default, metadata=dict(doc=doc, choices=choices, lo=lo, hi=hi, lo_open=lo_open))


@dataclasses.dataclass(frozen=True)
class SiteSpec:
    """The radar site (WGS84)."""

    latitude_deg: float = _f(DEFAULT_SITE[0], "geodetic latitude, degrees north", lo=-90, hi=90)
    longitude_deg: float = _f(DEFAULT_SITE[1], "longitude, degrees east", lo=-180, hi=360)
    height_m: float = _f(DEFAULT_SITE[2], "height above the ellipsoid, metres", lo=-500, hi=1e4)
    min_elevation_deg: float = _f(10.0, "elevation mask, degrees, in [0, 90)", lo=0, hi=89.999)


@dataclasses.dataclass(frozen=True)
class RadarSpec:
    """Stepped-frequency radar: f_m = carrier - B/2 + m·B/M, m = 0..M-1."""

    carrier_hz: float = _f(10.0e9, "band centre, Hz", lo=1e6, hi=1e12, lo_open=True)
    bandwidth_hz: float = _f(0.4e9, "bandwidth B, Hz (range resolution c/2B)", lo=0, hi=1e12, lo_open=True)
    n_freqs: int = _f(128, "frequencies per burst M >= 2 (range window M·c/2B)", lo=2, hi=65536)
    prf_hz: float = _f(50.0, "burst repetition frequency, Hz", lo=0, hi=1e7, lo_open=True)
    n_pulses: int = _f(128, "bursts (pulses) in the CPI N (at least 2: the rotation is measured between pulses); the CPI spans (N - 1)/PRF between the first and last pulse", lo=2, hi=1_000_000)
    precision: str = _f("single", "echo precision", choices=("single", "double"))
    polarization: str = _f("HH", "channel: XY transmits X and receives Y (HV: transmit H, receive V); H is horizontal "
                           "in the site's local horizon, across the line of sight (turntable: in the plane of the "
                           "turntable), V completes the right-handed triad with the line of sight (docs/radar.md); "
                           "HV, VH and full need target.amplitude = sbr (single-bounce models return HH = VV); full: "
                           "the four channels from one trace, echo_hh, echo_hv, echo_vh, echo_vv in the data files, "
                           "the methods image the channels of imaging.channels",
                           choices=("HH", "VV", "HV", "VH", "full"))
    peak_power_w: float = _f(0.0, "noise.snr_mode = radar_equation: peak transmit power P_t, W (0: not given)", lo=0,
                             hi=1e10)
    antenna_gain_db: float = _f(0.0, "radar_equation: antenna gain G, dBi, transmit = receive (0: from "
                                "antenna_diameter_m)", lo=0, hi=80)
    antenna_diameter_m: float = _f(0.0, "radar_equation: circular antenna diameter D, m, when antenna_gain_db is 0: "
                                   "G = η·(πD/λ)²", lo=0, hi=1000)
    aperture_efficiency: float = _f(0.6, "radar_equation: aperture efficiency η of antenna_diameter_m", lo=0,
                                    lo_open=True, hi=1)
    noise_figure_db: float = _f(3.0, "radar_equation: receiver noise figure F, dB", lo=0, hi=30)
    system_losses_db: float = _f(3.0, "radar_equation: system losses L, dB", lo=0, hi=60)
    noise_temperature_k: float = _f(290.0, "radar_equation: reference noise temperature T, K", lo=0, lo_open=True,
                                    hi=1e5)
    pulse_width_s: float = _f(0.0, "radar_equation: width τ of the pulse at each frequency step, s (noise bandwidth "
                              "1/τ): each step lasts 1/(prf_hz·n_freqs) and the transmitter is on for τ of it, so "
                              "the duty cycle τ·prf_hz·n_freqs must be <= 0.2; 0: from duty_cycle", lo=0)
    duty_cycle: float = _f(0.1, "radar_equation, pulse_width_s = 0: the fraction of each frequency step the "
                           "transmitter is on, in (0, 0.2] (a monostatic radar listens for the rest): τ = "
                           "duty_cycle/(prf_hz·n_freqs)", lo=0, lo_open=True, hi=MAX_DUTY_CYCLE)
    step_timing: str = _f("burst", "when each frequency step is sent: burst (every step of a burst at the pulse time, "
                          "an instantaneous burst) or stepped (step m at t_n + m·step_interval_s, the range tracker "
                          "compensating each step from the predicted motion: the TLE, or the [motion] table's "
                          "predicted orbit)", choices=("burst", "stepped"))
    step_interval_s: float = _f(0.0, "step_timing = stepped: time between frequency steps, s; 0: 1/(prf_hz·n_freqs); "
                                "a burst of n_freqs steps must fit in one pulse interval 1/prf_hz", lo=0)


@dataclasses.dataclass(frozen=True)
class TargetSpec:
    """Where the target is and what it is made of."""

    orbit: str = _f("tle", "motion model: a TLE seen from the site, or a turntable", choices=("tle", "turntable"))
    tle: str = _f(ISS_TLE, "TLE text (2 or 3 lines); used when tle_file is empty")
    tle_file: str = _f("", "TLE file (overrides tle); empty: use tle")
    tle_name: str = _f("", "satellite name or catalogue number to pick from a file of several; empty: the first")
    attitude: str = _f("lvlh", "attitude: nadir pointing, inertially fixed, or spinning", choices=("lvlh", "inertial", "spin"))
    spin_rate_deg_s: float = _f(0.0, "attitude = spin: rate, degrees per second")
    spin_axis: tuple = _f([0.0, 0.0, 1.0], "attitude = spin: body axis")
    orientation_deg: tuple = _f([], "the body's pose in its attitude frame: [roll, pitch, yaw] in degrees about body x, "
                               "y, z (applied yaw, then pitch, then roll); [] (empty): the model's own pose, a mesh file "
                               "as drawn and the built-in satellite at yaw 90°, its wings along the velocity and so "
                               "across the image plane of an overhead pass ([0, 0, 0] flies them along the orbit "
                               "normal, edge-on to such a pass)")
    turntable_rate_deg_s: float = _f(1.0, "orbit = turntable: rotation rate, degrees per second")
    turntable_range_m: float = _f(1.0e6, "orbit = turntable: range to the rotation centre, metres", lo=0, lo_open=True)
    model: str = _f("builtin", "mesh file (STL, OBJ, PLY, OFF, GLB/GLTF) or \"builtin\" (the built-in satellite); a "
                    "file flies as drawn (orientation_deg = []): `clisar model export` writes the built-in satellite "
                    "in the pose it flies, so that file images as \"builtin\" does (a file holding it in its body "
                    "frame, wings along y, is named in a warning)")
    model_sha256: str = _f("", "SHA-256 of the mesh file (written with a run's scene); when given, a mesh file with "
                           "other content is refused; empty: not checked")
    scale: float = _f(1.0, "mesh unit in metres (0.001 for millimetre CAD)", lo=0, lo_open=True)
    origin: str = _f("mass", "body origin", choices=("mass", "bbox", "file"))
    scatterers: str = _f("edges", "scatterer extraction", choices=("edges", "vertices", "surface", "facets"))
    spacing_m: float = _f(0.0, "contour sample spacing, metres; 0: half the range resolution", lo=0)
    amplitude: str = _f("uniform", "amplitude model: uniform (every scatterer 1 m²), area, specular, or "
                        "physical_optics (scatterers = facets: each lit facet's PO return per pulse, in √m²), or "
                        "sbr (shooting and bouncing rays: the scatterers are the ray paths' equivalent scattering "
                        "centres, multiple bounces and polarisation included; docs/radar.md)",
                        choices=("uniform", "area", "specular", "physical_optics", "sbr"))
    specular_exponent: float = _f(2.0, "amplitude = specular: cos^n lobe exponent", lo=0, lo_open=True)
    visibility: str = _f("backface", "visibility per pulse (amplitude = sbr: not applied, the rays shadow)",
                         choices=("none", "backface", "occlusion"))
    rays_per_wavelength: float = _f(10.0, "amplitude = sbr: rays per band-centre wavelength along each axis of the "
                                    "silhouette (tube side λ_c/this; the cost grows as its square)", lo=0, lo_open=True,
                                    hi=100)
    max_bounces: int = _f(3, "amplitude = sbr: reflections followed per ray (1: physical optics with shadowing)",
                          lo=1, hi=10)
    sbr_aspect_step_deg: float = _f(0.0, "amplitude = sbr: the aspect grid's step, degrees (the rays are traced at "
                                    "grid aspects and the centres' amplitudes interpolated between them); 0: from the "
                                    "band, 5.96°·B/f_c, which keeps the interpolation error within 1 % (0.24° for "
                                    "the default 400 MHz at 10 GHz; docs/radar.md)", lo=0, hi=10)


@dataclasses.dataclass(frozen=True)
class IntervalSpec:
    """When the CPI is: an explicit start, or centred on the best pass after a time."""

    start_utc: str = _f("", "first pulse, ISO 8601 UTC; empty: search for a pass")
    search_from_utc: str = _f(DEFAULT_SEARCH_START_UTC, "start of the pass search (start_utc empty), ISO 8601 UTC")
    search_days: float = _f(7.0, "how far to search, days", lo=0, hi=30, lo_open=True)
    max_epoch_days: float = _f(30.0, "the furthest the CPI (and the pass search's start) may lie from the TLE epoch, "
                               "days: SGP4's errors grow by 1-3 km per day, so a stale TLE is refused beyond it",
                               lo=0, lo_open=True, hi=3650)


@dataclasses.dataclass(frozen=True)
class ApertureSpec:
    """Which pulses are lost."""

    pattern: str = _f("random", "dropout pattern", choices=("none", "random", "gaps", "beam"))
    missing_fraction: float = _f(0.6, "pattern = random: fraction of pulses missing, [0, 1)", lo=0, hi=1)
    n_gaps: int = _f(2, "pattern = gaps: number of contiguous gaps", lo=0)
    gap_length: int = _f(16, "pattern = gaps: pulses per gap", lo=0)
    dwell_on: int = _f(8, "pattern = beam: pulses per dwell", lo=1)
    dwell_off: int = _f(8, "pattern = beam: pulses between dwells", lo=0)
    jitter: int = _f(0, "pattern = beam: dwell start jitter, pulses", lo=0)


@dataclasses.dataclass(frozen=True)
class NoiseSpec:
    """Receiver noise on the observed samples."""

    model: str = _f("class_a", "noise model", choices=("none", "awgn", "class_a"))
    snr_db: float = _f(-10.0, "SNR: mean signal power over observed samples / noise power, dB")
    A: float = _f(0.1, "model = class_a: impulsive index A in (0, 1e6] (large A is Gaussian: use awgn)", lo=0,
                  lo_open=True, hi=1e6)
    gamma: float = _f(0.01, "model = class_a: Gaussian-to-impulsive power ratio Γ (> 0)", lo=0, lo_open=True)
    convention: str = _f("auto", "model = class_a: which power the SNR or the link budget sets, the total "
                         "(Gaussian + impulsive) or the Gaussian background (the impulses add theirs on top, "
                         "σ_i² = σ_g²/Γ); auto: total with snr_mode = given (snr_db counts the total power), gaussian "
                         "with snr_mode = radar_equation (the thermal noise k·T·F/τ is the Gaussian part)",
                         choices=("auto", "total", "gaussian"))
    snr_mode: str = _f("given", "given: snr_db sets the SNR; radar_equation: the noise power per sample follows "
                       "from the link budget in [radar] at each pulse's range (the echo in √m², the noise-equivalent "
                       "RCS (4π)³R⁴kTFL/(τ·P_t·G²·λ²), L the losses); snr_db is then unused", choices=("given", "radar_equation"))

    @property
    def power_convention(self) -> str:
        """``convention`` with "auto" resolved: "gaussian" in radar_equation mode, else "total"."""
        if self.convention != "auto":
            return self.convention
        return "gaussian" if self.snr_mode == "radar_equation" else "total"


@dataclasses.dataclass(frozen=True)
class MotionSpec:
    """Imperfect motion knowledge (docs/numerics.md §8): the echo comes from the true motion, the
    compensation from a predicted one; every model is off by default (0 / empty)."""

    along_track_error_m: float = _f(0.0, "orbit prediction: position error of the predicted state at the CPI centre "
                                    "along track, metres (a timing error of the pass)")
    radial_error_m: float = _f(0.0, "orbit prediction: radial position error at the CPI centre, metres")
    cross_track_error_m: float = _f(0.0, "orbit prediction: cross-track position error at the CPI centre, metres")
    velocity_error_m_s: tuple = _f([0.0, 0.0, 0.0], "orbit prediction: velocity error at the CPI centre [along track, "
                                   "radial, cross track], m/s")
    predicted_tle: str = _f("", "orbit prediction: a second TLE of the same satellite (2 or 3 lines) for the "
                            "compensation, instead of the state errors above; empty: none")
    predicted_tle_file: str = _f("", "orbit prediction: a file holding that TLE (overrides predicted_tle)")
    range_jitter_m: float = _f(0.0, "range tracking: standard deviation of the per-pulse range jitter, metres", lo=0)
    range_jitter_correlation_s: float = _f(0.0, "range tracking: correlation time of the jitter (first-order "
                                           "Gauss-Markov), seconds; 0: white", lo=0)
    range_drift_m: tuple = _f([], "range tracking: polynomial drift [d1, d2, ...]: sum of d_k·τ^k metres, τ the slow "
                              "time over half the CPI (±1 at its ends)")
    phase_noise_rms_rad: float = _f(0.0, "phase: RMS of the per-pulse phase noise over the CPI, radians", lo=0)
    phase_noise_exponent: float = _f(0.0, "phase: power-law spectrum f^-exponent of the phase noise (0 white, 2 a "
                                     "random walk)", lo=0, hi=6)
    quadratic_phase_rad: float = _f(0.0, "phase: quadratic term q·τ², radians at the CPI ends")
    cubic_phase_rad: float = _f(0.0, "phase: cubic term c·τ³, radians at the CPI ends")

    def errors(self):
        """The :class:`clisar.motion.MotionErrors` of this table (the predicted TLE as text)."""
        from ..motion import MotionErrors

        text = Path(self.predicted_tle_file).expanduser().read_text() if self.predicted_tle_file else self.predicted_tle
        return MotionErrors(along_track_error_m=self.along_track_error_m, radial_error_m=self.radial_error_m,
                            cross_track_error_m=self.cross_track_error_m,
                            velocity_error_m_s=tuple(self.velocity_error_m_s), predicted_tle=text,
                            range_jitter_m=self.range_jitter_m, range_jitter_correlation_s=self.range_jitter_correlation_s,
                            range_drift_m=tuple(self.range_drift_m), phase_noise_rms_rad=self.phase_noise_rms_rad,
                            phase_noise_exponent=self.phase_noise_exponent, quadratic_phase_rad=self.quadratic_phase_rad,
                            cubic_phase_rad=self.cubic_phase_rad)

    @property
    def active(self) -> bool:
        return bool(any((self.along_track_error_m, self.radial_error_m, self.cross_track_error_m,
                         *self.velocity_error_m_s, self.range_jitter_m, *self.range_drift_m, self.phase_noise_rms_rad,
                         self.quadratic_phase_rad, self.cubic_phase_rad))
                    or self.predicted_tle.strip() or self.predicted_tle_file)


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """Per-method overrides of the imaging defaults; 0 / "" keep the default."""

    lam: float | str = _f(0.0, "sparsity weight: a number (read through imaging.lam_scale), \"auto\" or "
                          "\"min_entropy\"; 0 or \"\": the imaging default (omp: its noise threshold)", lo=0,
                          choices=("",) + LAM_RULES)
    loss: str = _f("", "admm, iadmm, fista: data term (l2; lad and huber resist impulsive noise; fista: l2 or huber); "
                   "empty: l2", choices=("", "l2", "lad", "huber"))
    max_iter: int = _f(0, "iterations (ADMM, FISTA) or atoms (OMP); 0: the method's default", lo=0)
    tol: float = _f(0.0, "stopping tolerance; 0: the method's default", lo=0)
    window: str = _f("", "rd: window; empty: the imaging window", choices=("", "none", "hann", "hamming", "taylor"))
    rho: float = _f(0.0, "admm/iadmm: penalty δ (the start for iadmm); 0: the rule's default (admm: 1)", lo=0)
    penalty: str = _f("", "iadmm: penalty rule; empty: adaptive (scale-invariant start, over-relaxation, "
                      "relative-residual guard)", choices=("", "adaptive", "residual_balancing"))
    alpha: float = _f(0.0, "admm/iadmm: over-relaxation α in (0, 2); 0: the rule's default (1.6 adaptive, else 1)",
                      lo=0, hi=2)
    mu: float = _f(0.0, "iadmm: residual ratio μ of the guard; 0: the rule's default", lo=0)
    tau: float = _f(0.0, "iadmm: penalty factor τ; 0: the default 2", lo=0)
    balance: str = _f("", "iadmm: the guard on absolute or relative residuals; empty: the rule's default",
                      choices=("", "absolute", "relative"))
    huber_delta: float = _f(0.0, "loss = huber: δ in the data's units; 0: 1.5 × the robust residual scale of a LAD "
                            "pilot", lo=0)


@dataclasses.dataclass(frozen=True)
class ImagingSpec:
    """Reconstruction methods and their parameters."""

    methods: tuple = _f(["rd", "omp", "admm", "iadmm", "iadmm_lad"],
                       "methods to run, in order; an entry method_loss runs the method with that data term "
                       "and the method's settings (iadmm_lad: iadmm with the LAD loss, beside the l2 iadmm); a plug-in's "
                       "method (entry-point group clisar.methods) by its name", choices=_method_labels)
    channels: tuple = _f(["hh"], "channels to image with every method (hh, hv, vh, vv): with radar.polarization = "
                         "full any of the four, the results of a channel other than hh named <method>_<channel>; with "
                         "a single channel only that one, the primary echo (the default [\"hh\"] stands for it)",
                         choices=("hh", "hv", "vh", "vv"))
    lam: float | str = _f("auto", "sparsity weight λ: \"auto\" (from the noise: 0.8·√(ln N) noise scales of the "
                          "back-projected residual; omp stops at its noise threshold), \"min_entropy\" (the "
                          "sharpest image of a λ sweep; biased to over-sparse images) or a number read through "
                          "lam_scale", lo=0, choices=LAM_RULES)
    lam_scale: str = _f("max", "a numeric λ relative to λ_max (1: the zero image), to the noise scale, or absolute "
                        "(in the data's units under dft)", choices=("max", "noise", "absolute"))
    dft: str = _f("unitary", "DFT convention of the stated problem: unitary, or the paper's unnormalised matrices "
                  "(λ and δ = rho in their units)", choices=("unitary", "unnormalised"))
    max_iter: int = _f(0, "iterations / atoms; 0: each method's default", lo=0)
    tol: float = _f(0.0, "stopping tolerance; 0: each method's default", lo=0)
    window: str = _f("none", "range-Doppler window", choices=("none", "hann", "hamming", "taylor"))
    formation: str = _f("auto", "image formation: rd (the range-Doppler model, every method), polar (the far-field model "
                        "on each sample's true spatial frequency: rd is the polar-format image by a 2-D NUFFT, admm, "
                        "iadmm and fista solve the sparse problem on that model), backprojection (the same on the exact "
                        "geometry, each pixel's true range), or auto (the default: polar where the geometry predicts "
                        "migration beyond one cell and the method runs on the polar model, else rd); omp and the robust losses "
                        "need rd", choices=("rd", "polar", "backprojection", "auto"))
    backprojection: str = _f("auto", "formation = backprojection: its form, exact (the direct sum over frequencies), "
                             "interpolated (range-compressed: one FFT per pulse, each pixel interpolates its profile), "
                             "factorized (sub-apertures merged in log2 stages), or auto (interpolated where its stated "
                             "error is below 1e-3 and the frequencies are uniform, else exact)",
                             choices=("auto", "exact", "interpolated", "factorized"))
    backprojection_oversample: float = _f(8.0, "formation = backprojection, the fast forms: oversampling of the range "
                                          "profiles, 2 to 64", lo=2.0, hi=64.0)
    backprojection_kernel: str = _f("cubic", "formation = backprojection, the fast forms: interpolation of the range "
                                    "profiles, a 4-tap Lagrange cubic or an 8-tap windowed sinc",
                                    choices=("cubic", "sinc"))
    range_alignment: str = _f("none", "align the pulses' range profiles before imaging: envelope correlation per pulse "
                              "(follows jitter), or the linear walk of minimum entropy of the average profile (robust)",
                              choices=("none", "correlation", "entropy"))
    autofocus: str = _f("none", "estimate and remove a per-pulse phase before imaging: phase gradient autofocus, "
                        "minimum-entropy autofocus, or joint (admm, iadmm, fista on the range-Doppler model alternate "
                        "with a per-pulse phase update; the other methods take the minimum-entropy estimate)",
                        choices=("none", "pga", "entropy", "joint"))
    entropy_order: float | str = _f("auto", "autofocus = entropy (and joint's start): order α of the entropy "
                                    "minimised, 1 the Shannon entropy, otherwise the Rényi entropy ln(Σp^α)/(1 − α); "
                                    "below 1 less biased by an extended target's glints (the ISS at +10 dB: 0.08 rad "
                                    "RMS at 0.75, 0.11 at 1) but further off where pulses are missing; \"auto\": 0.75 "
                                    "with every pulse observed on the range-Doppler image, else 1; or a number in "
                                    "[0.5, 1]", lo=0.5, hi=1.0,
                                    choices=("auto",))
    fft: str = _f("auto", "FFT provider: auto (mkl when installed, else host, on CPU devices; vkfft on GPUs), vkfft, "
                  "host (pocketfft) or mkl (the optional extra clisar[mkl])", choices=("auto", "vkfft", "host", "mkl"))
    cfar_pfa: float = _f(1e-4, "detection scores (pd, false_alarms): false-alarm probability per cell of the "
                         "cell-averaging CFAR on each image's |X|², in (0, 0.1]", lo=0, lo_open=True, hi=0.1)
    cfar_guard: int = _f(2, "detection scores: CFAR guard cells on each side of the cell under test", lo=0, hi=64)
    cfar_train: int = _f(4, "detection scores: CFAR training cells on each side beyond the guard cells", lo=1, hi=256)
    rd: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for rd"))
    omp: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for omp"))
    admm: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for admm"))
    iadmm: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for iadmm"))
    fista: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for fista"))
    sbl: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for sbl"))

    def migration_warning(self, geometry) -> str | None:
        """The migration warning of ``geometry`` (a CPIGeometry with its scatterers' migration) for
        the formation each method images with: None unless scatterers migrate beyond one cell
        and some method images on the range-Doppler model (formation "rd", or "auto" for omp and
        the robust losses), which assumes less than one cell; polar format and back-projection
        follow the migration."""
        from ..imaging import resolve_formation

        mig = getattr(geometry, "migration", None)
        if mig is None or not mig.exceeds_one_cell:
            return None
        on_rd = []
        for label in self.methods:
            s = self.settings(label)
            formation = resolve_formation(s.get("formation", "rd"), s["method"], s.get("loss", "l2"), geometry,
                                           lam=s.get("lam", "auto"), lam_scale=s.get("lam_scale", "max"),
                                           dft=s.get("dft", "unitary"), engine="opencl", upsample=1)
            if formation == "rd":
                on_rd.append(label)
        if not on_rd:
            return None
        which = ", ".join(on_rd)
        if self.formation == "rd":
            return (f"{mig.describe()}; range-Doppler imaging and the Fourier sparse model (imaging.formation = "
                    f"\"rd\": {which}) assume less than one cell: image on the true k-space samples (imaging.formation = "
                    f"\"polar\" or \"auto\") or on the exact geometry (\"backprojection\"), or shorten the CPI or "
                    f"lower the bandwidth")
        return (f"{mig.describe()}; {which} image on the range-Doppler model even with imaging.formation = "
                f"\"auto\" (omp, the robust losses and a λ other than \"auto\" or relative to λ_max need it), which "
                f"assumes less than one cell: image with rd, admm, iadmm or fista (l2 loss) there, or shorten the CPI "
                f"or lower the bandwidth")

    def settings(self, label: str) -> dict:
        """Keyword arguments for ``clisar.reconstruct`` for one ``methods`` entry (defaults
        resolved; a ``<method>_<loss>`` variant takes the method's table with that loss). Which
        settings apply is what the method declares in the registry (:mod:`clisar.imaging.methods`);
        a method without a table here (a plug-in) takes the imaging-wide values."""
        spec, loss = _methods.check_label(label, "imaging.methods")
        method = spec.name
        over = getattr(self, method) if method in _METHOD_TABLES else MethodSpec()
        out = {"method": method, "fft": self.fft}
        if self.formation != "rd":
            out["formation"] = self.formation
        if self.formation == "backprojection" and "backprojection" in spec.formations:
            out.update(backprojection=self.backprojection, backprojection_oversample=float(self.backprojection_oversample),
                       backprojection_kernel=self.backprojection_kernel)
        if self.range_alignment != "none":
            out["range_alignment"] = self.range_alignment
        if self.autofocus != "none":
            joint_ok = spec.joint and self.formation in ("rd", "auto")
            out["autofocus"] = self.autofocus if (self.autofocus != "joint" or joint_ok) else "entropy"
            if out["autofocus"] == "joint":
                # its phase fit is the range-Doppler model's: the method images there, and so do
                # its reference and uncorrected solves and the migration warning's account of it
                out.pop("formation", None)
            if self.entropy_order != "auto" and self.autofocus != "pga":
                out["entropy_order"] = float(self.entropy_order)
        if spec.lam != "none":
            lam = over.lam if over.lam not in (0, 0.0, "") else self.lam
            out["lam"] = lam
            out["lam_scale"] = self.lam_scale
            out["dft"] = self.dft
        if len(spec.losses) > 1:
            out["loss"] = loss or over.loss or spec.losses[0]
            if out["loss"] == "huber" and over.huber_delta:
                out["huber_delta"] = float(over.huber_delta)
        max_iter = over.max_iter or self.max_iter
        if max_iter and spec.iterative:
            out["max_iter"] = int(max_iter)
        tol = over.tol or self.tol
        if tol and spec.iterative:
            out["tol"] = float(tol)
        if "window" in spec.options:
            out["window"] = over.window or self.window
        for key in ("rho", "alpha", "mu", "tau"):
            if key in spec.options and getattr(over, key):
                out[key] = float(getattr(over, key))
        for key in ("balance", "penalty"):
            if key in spec.options and getattr(over, key):
                out[key] = getattr(over, key)
        return out


#: the methods with a table of overrides (``[imaging.<method>]``)
_METHOD_TABLES = tuple(f.name for f in dataclasses.fields(ImagingSpec) if f.type == "MethodSpec")


@dataclasses.dataclass(frozen=True)
class OutputSpec:
    """The data files a run writes beside its report and figures."""

    formats: tuple = _f(list(DEFAULT_FORMATS), "data files to write: npz (data.npz) and mat (data.mat, MATLAB/Octave), "
                        "netcdf (data.nc, NetCDF-4 with labelled dimensions and units; the extra clisar[netcdf]), "
                        "sicd (image_<method>.sicd) and cphd (data.cphd; both the extra clisar[sarpy]); a format "
                        "whose extra is not installed is refused before the run", choices=FORMATS)


@dataclasses.dataclass(frozen=True)
class Scene:
    """A complete, reproducible run description."""

    name: str = _f("default", "a label for reports")
    seed: int = _f(1, "seed of every random choice (mask, noise, surface sampling)", lo=0)
    device: str = _f("", "OpenCL device selection (see `clisar devices`); empty: CLISAR_DEVICE, then GPU, then CPU")
    site: SiteSpec = dataclasses.field(default_factory=SiteSpec, metadata=dict(doc=SiteSpec.__doc__))
    radar: RadarSpec = dataclasses.field(default_factory=RadarSpec, metadata=dict(doc=RadarSpec.__doc__))
    target: TargetSpec = dataclasses.field(default_factory=TargetSpec, metadata=dict(doc=TargetSpec.__doc__))
    interval: IntervalSpec = dataclasses.field(default_factory=IntervalSpec, metadata=dict(doc=IntervalSpec.__doc__))
    aperture: ApertureSpec = dataclasses.field(default_factory=ApertureSpec, metadata=dict(doc=ApertureSpec.__doc__))
    noise: NoiseSpec = dataclasses.field(default_factory=NoiseSpec, metadata=dict(doc=NoiseSpec.__doc__))
    motion: MotionSpec = dataclasses.field(default_factory=MotionSpec, metadata=dict(doc=MotionSpec.__doc__))
    imaging: ImagingSpec = dataclasses.field(default_factory=ImagingSpec, metadata=dict(doc=ImagingSpec.__doc__))
    output: OutputSpec = dataclasses.field(default_factory=OutputSpec, metadata=dict(doc=OutputSpec.__doc__))

    def replace(self, **changes) -> "Scene":
        """A copy with dotted-key changes, e.g. ``replace(**{"noise.snr_db": 10})``; validated."""
        data = scene_to_dict(self)
        for key, value in changes.items():
            if key in _TOP_KEYS:
                key = f"scene.{key}"  # name, seed and device live in the [scene] table
            node = data
            parts = key.split(".")
            for p in parts[:-1]:
                node = node.setdefault(p, {})
            node[parts[-1]] = value
        return scene_from_dict(data)


_TOP_KEYS = ("name", "seed", "device")

#: What ``clisar demo`` runs (the default of every field).
DEFAULT_SCENE = Scene()


def scene_from_dict(data: dict) -> Scene:
    """Validated :class:`Scene` from nested dictionaries (missing keys take their defaults).

    The top-level keys of the ``[scene]`` table (name, seed, device) may be given either at the
    top level or inside ``scene``, not both."""
    data = dict(data)
    top = data.pop("scene", {})
    if not isinstance(top, dict):
        raise SceneError(f"scene: expected a table of keys, got {top!r}")
    for key in set(top) & set(data):
        raise SceneError(f"scene.{key}: given twice, as [scene] {key} = {top[key]!r} and at the top level as "
                         f"{key} = {data[key]!r}; keep one")
    merged = {**top, **data}
    scene = build_spec(Scene, merged, "")
    cross_checks(scene)
    return scene


def scene_to_dict(scene: Scene) -> dict:
    """Nested dictionaries (TOML tables) of a scene; name, seed and device under ``scene``."""
    out = _lists(dataclasses.asdict(scene))
    out = {"scene": {k: out.pop(k) for k in ("name", "seed", "device")}, **out}
    return out


def _lists(obj):
    """``asdict`` output with tuples as lists (what TOML and JSON hold)."""
    if isinstance(obj, dict):
        return {k: _lists(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_lists(v) for v in obj]
    return obj
