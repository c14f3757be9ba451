"""Scene descriptions: TOML files and the equivalent dataclasses, validated with clear errors.

A scene says everything a run needs: the radar site, the radar, the target (orbit or turntable,
mesh, scatterers, visibility, attitude), the imaging interval, the sparse aperture, the noise
and the imaging methods, plus device and seed. :func:`load_scene` reads a TOML file,
:func:`scene_to_toml` writes one (commented), :data:`DEFAULT_SCENE` is what ``clisar demo`` runs.

Optional values are written as ``""`` (strings) or ``0`` (numbers) in TOML, which has no null;
each field's comment says what the empty value means.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import functools
import hashlib
import math
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from .data import DEFAULT_SEARCH_START_UTC, DEFAULT_SITE, ISS_TLE
from .errors import ClisarValueError

if TYPE_CHECKING:
    import os

__all__ = ["Scene", "SiteSpec", "RadarSpec", "TargetSpec", "IntervalSpec", "ApertureSpec", "NoiseSpec",
           "ImagingSpec", "MethodSpec", "SceneError", "DEFAULT_SCENE", "load_scene", "scene_from_dict",
           "scene_to_dict", "scene_to_toml", "portable_scene", "PRESETS", "preset_scene", "IMAGING_METHODS", "METHOD_LABELS", "method_label", "rekeyed"]

IMAGING_METHODS = ("rd", "omp", "admm", "iadmm", "fista")
#: ``imaging.methods`` entries: a method, or ``<method>_<loss>`` for a robust-loss variant that
#: takes the method's settings with that loss (so "iadmm" and "iadmm_lad" can run side by side)
METHOD_LABELS = IMAGING_METHODS + ("admm_lad", "admm_huber", "iadmm_lad", "iadmm_huber", "fista_huber")
LAM_RULES = ("auto", "min_entropy")


def method_label(label: str) -> tuple[str, str]:
    """(method, loss override or "") of an ``imaging.methods`` entry."""
    method, _, loss = label.partition("_")
    return method, loss


class SceneError(ClisarValueError):
    """A scene file or dictionary is invalid; the message names the key path."""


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
                              "1/τ); 0: the whole dwell per step, 1/(prf_hz·n_freqs)", lo=0)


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
                        "physical_optics (scatterers = facets: each lit facet's PO return per pulse, in √m²)",
                        choices=("uniform", "area", "specular", "physical_optics"))
    specular_exponent: float = _f(2.0, "amplitude = specular: cos^n lobe exponent", lo=0, lo_open=True)
    visibility: str = _f("backface", "visibility per pulse", choices=("none", "backface", "occlusion"))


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
    convention: str = _f("total", "noise power in the SNR: total (Gaussian + impulsive) or Gaussian background "
                         "(radar_equation: which of the two the thermal noise power k·T·F/τ is)",
                         choices=("total", "gaussian"))
    snr_mode: str = _f("given", "given: snr_db sets the SNR; radar_equation: the noise power per sample follows "
                       "from the link budget in [radar] at each pulse's range (the echo in √m², the noise-equivalent "
                       "RCS (4π)³R⁴kTFL/(τ·P_t·G²·λ²), L the losses); snr_db is then unused", choices=("given", "radar_equation"))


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
        from .motion import MotionErrors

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
                       "and the method's settings (iadmm_lad: iadmm with the LAD loss, beside the l2 iadmm)", choices=METHOD_LABELS)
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
    rd: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for rd"))
    omp: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for omp"))
    admm: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for admm"))
    iadmm: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for iadmm"))
    fista: MethodSpec = dataclasses.field(default_factory=MethodSpec, metadata=dict(doc="overrides for fista"))

    def migration_warning(self, geometry) -> str | None:
        """The migration warning of ``geometry`` (a CPIGeometry with its scatterers' migration) for
        the formation each method images with: None unless scatterers migrate beyond one cell
        and some method images on the range-Doppler model (formation "rd", or "auto" for omp and
        the robust losses), which assumes less than one cell; polar format and back-projection
        follow the migration."""
        from .imaging import _resolve_formation

        mig = getattr(geometry, "migration", None)
        if mig is None or not mig.exceeds_one_cell:
            return None
        on_rd = []
        for label in self.methods:
            s = self.settings(label)
            formation = _resolve_formation(s.get("formation", "rd"), s["method"], s.get("loss", "l2"), geometry,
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
        resolved; a ``<method>_<loss>`` variant takes the method's table with that loss)."""
        method, loss = method_label(label)
        over = getattr(self, method)
        out = {"method": method, "fft": self.fft}
        if self.formation != "rd":
            out["formation"] = self.formation
        if self.range_alignment != "none":
            out["range_alignment"] = self.range_alignment
        if self.autofocus != "none":
            joint_ok = method in ("admm", "iadmm", "fista") and self.formation in ("rd", "auto")
            out["autofocus"] = self.autofocus if (self.autofocus != "joint" or joint_ok) else "entropy"
            if out["autofocus"] == "joint":
                # its phase fit is the range-Doppler model's: the method images there, and so do
                # its reference and uncorrected solves and the migration warning's account of it
                out.pop("formation", None)
            if self.entropy_order != "auto" and self.autofocus != "pga":
                out["entropy_order"] = float(self.entropy_order)
        if method != "rd":
            lam = over.lam if over.lam not in (0, 0.0, "") else self.lam
            out["lam"] = lam
            out["lam_scale"] = self.lam_scale
            out["dft"] = self.dft
        if method in ("admm", "iadmm", "fista"):
            out["loss"] = loss or over.loss or "l2"
            if out["loss"] == "huber" and over.huber_delta:
                out["huber_delta"] = float(over.huber_delta)
        max_iter = over.max_iter or self.max_iter
        if max_iter and method != "rd":
            out["max_iter"] = int(max_iter)
        tol = over.tol or self.tol
        if tol and method != "rd":
            out["tol"] = float(tol)
        if method == "rd":
            out["window"] = over.window or self.window
        if method in ("admm", "iadmm") and over.rho:
            out["rho"] = float(over.rho)
        if method in ("admm", "iadmm") and over.alpha:
            out["alpha"] = float(over.alpha)
        if method == "iadmm":
            for key in ("mu", "tau"):
                if getattr(over, key):
                    out[key] = float(getattr(over, key))
            if over.balance:
                out["balance"] = over.balance
            if over.penalty:
                out["penalty"] = over.penalty
        return out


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

#: Radars of ``clisar scene init --preset``: {name: (what it is, dotted-key changes to the
#: default scene)}. Each keeps the default pass (rotation ≈ 0.0156 rad/s at culmination), so the
#: CPI N/PRF is chosen for square cells, λ/(2·Δθ) = c/(2B), and M = N cells cover the built-in
#: satellite (13.6 m) with margin. Where the satellite migrates through range cells (ku, w) the
#: preset images with formation "auto" and the methods it puts on the polar model, so that
#: nothing it runs by default is smeared by the migration (nor warns of it).
_POLAR_DEFAULTS = {"imaging.formation": "auto", "imaging.methods": ["rd", "admm", "iadmm"]}
PRESETS = {
    "x": ("X band, 10 GHz centre, 400 MHz (the default scene): 0.375 m cells over a 48 m window, 128 × 128 "
          "samples, a 2.56 s CPI; the satellite migrates < 1 range cell, so range-Doppler holds", {}),
    "ku": ("Ku band, 16.7 GHz centre, 2.1 GHz (a TIRA-like imaging radar): 7.1 cm cells over an 18.3 m window, "
           "256 × 256 samples, an 8.2 s CPI; the wing tips migrate through ~12 range cells, which range-Doppler "
           "smears: imaging.formation = \"auto\" images rd, admm and iadmm on their true k-space samples (the polar "
           "model; \"backprojection\": the exact geometry); omp, the robust losses or formation \"rd\" image on "
           "the range-Doppler model and warn of the migration",
           {"radar.carrier_hz": 16.7e9, "radar.bandwidth_hz": 2.1e9, "radar.n_freqs": 256, "radar.n_pulses": 256,
            "radar.prf_hz": 31.2, **_POLAR_DEFAULTS}),
    "w": ("W band, 96 GHz centre, 8 GHz (a HUSIR-like imaging radar): 1.9 cm cells over a 19.2 m window, "
          "1024 × 1024 samples, a 5.3 s CPI; the wing tips migrate through ~30 range cells: imaging.formation = "
          "\"auto\" images rd, admm and iadmm on the polar model (the rd image in about a second); omp, the robust "
          "losses or formation \"rd\" image on the range-Doppler model and warn of the migration; back-projection "
          "of the whole grid costs ~1e12 terms (minutes on a GPU, about 8 minutes on a 2-core CPU)",
          {"radar.carrier_hz": 96e9, "radar.bandwidth_hz": 8e9, "radar.n_freqs": 1024, "radar.n_pulses": 1024,
           "radar.prf_hz": 193.0, **_POLAR_DEFAULTS}),
}


def preset_scene(name: str) -> Scene:
    """The default scene with the radar of preset ``name`` (see :data:`PRESETS`)."""
    if name not in PRESETS:
        raise SceneError(f"preset: expected one of {', '.join(repr(p) for p in PRESETS)}, got {name!r}")
    changes = PRESETS[name][1]
    return DEFAULT_SCENE.replace(**changes, name=f"preset-{name}") if changes else DEFAULT_SCENE


# ---------------------------------------------------------------------------------------------
# dict <-> dataclass with validation
# ---------------------------------------------------------------------------------------------
@contextlib.contextmanager
def rekeyed(names: dict):
    """Re-raise a :class:`ClisarError` whose message starts with an argument name of
    ``names`` (``"A: ..."``) as a :class:`SceneError` naming the scene key (``"noise.A: ..."``):
    for errors only a later stage can see, so that the user reads the key they wrote."""
    from .errors import ClisarError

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
    if want == "tuple" and choices is None and not all(map(_finite, value)):
        # the numeric lists: a NaN would surface later under another module's argument name
        raise SceneError(f"{path}: expected a list of finite numbers, got {list(value)!r}")
    return value


def _build(cls, data, path: str):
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
            kwargs[key] = _build(type(f.default_factory()), value, where)
        else:
            kwargs[key] = _convert(where, f, value)
    return cls(**kwargs)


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
    scene = _build(Scene, merged, "")
    _cross_checks(scene)
    return scene


def _cross_checks(scene: Scene) -> None:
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
    if t.amplitude == "physical_optics" and t.scatterers != "facets":
        raise SceneError(f"target.scatterers: target.amplitude = physical_optics sums the return of each facet; "
                         f"expected scatterers = \"facets\", got {t.scatterers!r}")
    if scene.noise.snr_mode == "radar_equation":
        if not r.peak_power_w > 0:
            raise SceneError("radar.peak_power_w: noise.snr_mode = radar_equation needs the peak transmit power; got "
                             f"{r.peak_power_w!r} (0: not given)")
        if not (r.antenna_gain_db > 0 or r.antenna_diameter_m > 0):
            raise SceneError("radar.antenna_gain_db: noise.snr_mode = radar_equation needs the antenna gain "
                             "(or radar.antenna_diameter_m); got neither")
        dwell = 1.0 / (r.prf_hz * r.n_freqs)
        if r.pulse_width_s > dwell:
            raise SceneError(f"radar.pulse_width_s: {r.pulse_width_s:g} s is longer than the dwell per frequency step, "
                             f"1/(radar.prf_hz × radar.n_freqs) = {dwell:g} s")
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
    a = scene.aperture
    if a.pattern == "random" and not a.missing_fraction < 1:
        raise SceneError(f"aperture.missing_fraction: expected a fraction in [0, 1), got {a.missing_fraction!r}")
    if not scene.interval.start_utc and not scene.interval.search_from_utc and t.orbit == "tle":
        raise SceneError("interval.start_utc: expected a start time or interval.search_from_utc, got neither")


def _check_model_formation(im: ImagingSpec) -> None:
    """imaging.formation = "polar" | "backprojection": the methods and settings those models take."""
    form = im.formation
    for label in im.methods:
        method, loss = method_label(label)
        if method not in ("rd", "admm", "iadmm", "fista"):
            raise SceneError(f"imaging.formation: {form!r} images with rd and the sparse solvers admm, iadmm and fista; "
                             f"imaging.methods has {label!r}, which needs formation = \"rd\" (or \"auto\")")
        if method != "rd":
            settings = im.settings(label)
            if settings.get("loss", "l2") != "l2":
                raise SceneError(f"imaging.formation: {method} on the {form} model takes the l2 loss; imaging.methods "
                                 f"has {label!r}")
            if settings["lam"] == "min_entropy" or (settings["lam"] != "auto" and im.lam_scale != "max"):
                raise SceneError(f"imaging.lam: {method} on the {form} model takes \"auto\" or a number relative to "
                                 f"λ_max (imaging.lam_scale = \"max\"), got lam = {settings['lam']!r}, "
                                 f"lam_scale = {im.lam_scale!r}")
            if settings.get("dft", "unitary") != "unitary":
                raise SceneError(f"imaging.dft: {method} on the {form} model is stated with the unitary scaling, got "
                                 f"{settings['dft']!r}")


def _check_mesh_hash(t: TargetSpec) -> None:
    want = t.model_sha256.strip().lower()
    if len(want) != 64 or any(c not in "0123456789abcdef" for c in want):
        raise SceneError(f"target.model_sha256: expected 64 hexadecimal digits (a SHA-256), got {t.model_sha256!r}")
    if t.model == "builtin":
        raise SceneError("target.model_sha256: checks a mesh file, but target.model is \"builtin\"; leave it empty")
    got = _sha256(Path(t.model).expanduser())
    if got != want:
        raise SceneError(f"target.model_sha256: {t.model!r} has SHA-256 {got[:16]}…, the scene expects {want[:16]}… "
                         "(the mesh changed since the scene was written); point target.model at the mesh the scene "
                         "was made with, or empty target.model_sha256 to accept this one")


def _sha256(path: Path) -> str:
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


def portable_scene(scene: Scene) -> tuple[Scene, dict]:
    """The scene as a run's output folder stores it, so that a copy of the folder re-runs
    anywhere: a TLE read from ``target.tle_file`` (the satellite ``target.tle_name`` picks) is
    written as ``target.tle`` text (and ``motion.predicted_tle_file`` as ``motion.predicted_tle``), and a mesh file is copied beside the scene file under its
    own name (``target.model`` then names the copy, which :func:`load_scene` reads relative to
    the scene file) with its SHA-256 in ``target.model_sha256``. A ``.gltf`` (whose buffers are
    other files) is not copied; it is named by its absolute path.

    Returns (scene, {file name: bytes}): the scene to write (not re-validated here, as its mesh
    name is relative to the folder it will be written to) and the files to write beside it.
    """
    t = scene.target
    changes, files = {}, {}
    if t.orbit == "tle" and t.tle_file:
        from .orbit import Satellite

        sat = Satellite.from_tle_file(t.tle_file, select=t.tle_name or None)
        changes.update(tle=f"{sat.name}\n{sat.line1}\n{sat.line2}", tle_file="", tle_name="")
    if t.model != "builtin":
        path = Path(t.model).expanduser().resolve()
        if path.suffix.lower() == ".gltf":
            changes.update(model=str(path), model_sha256=_sha256(path))
        else:
            files[path.name] = data = path.read_bytes()
            changes.update(model=path.name, model_sha256=hashlib.sha256(data).hexdigest())
    mo = scene.motion
    motion_changes = {}
    if mo.predicted_tle_file:
        motion_changes = dict(predicted_tle=Path(mo.predicted_tle_file).expanduser().read_text().strip(),
                              predicted_tle_file="")
    if not changes and not motion_changes:
        return scene, files
    return dataclasses.replace(scene, target=dataclasses.replace(t, **changes),
                               motion=dataclasses.replace(mo, **motion_changes)), files


def _check_tle(scene: Scene) -> None:
    """Parse the TLE (checksums, fields) and check the interval against its epoch, naming the keys."""
    from .errors import ClisarError
    from .orbit import Satellite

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
        from .errors import ClisarError
        from .orbit import Satellite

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


def read_toml(path, what: str = "scene file") -> dict:
    """The tables of a TOML file; a SceneError names the file when it cannot be read or parsed."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise SceneError(f"{what} {str(path)!r}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[:exc.start].count(b"\n") + 1
        raise SceneError(f"{what} {str(path)!r}: not UTF-8 text (byte {exc.object[exc.start]:#04x} on line {line}); "
                         "TOML files are UTF-8: save it with that encoding") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{what} {str(path)!r}: not valid TOML ({exc})") from None


def load_scene(path: os.PathLike | str) -> Scene:
    """Read and validate a TOML scene file."""
    path = Path(path)
    data = read_toml(path)
    base = path.parent
    scene = scene_from_dict(_resolve_paths(data, base))
    return scene


def _resolve_paths(data: dict, base: Path) -> dict:
    """Mesh and TLE file names relative to the scene file's folder."""
    target = data.get("target")
    if isinstance(target, dict):
        target = dict(target)
        for key in ("tle_file", "model"):
            value = target.get(key)
            if isinstance(value, str) and value and value != "builtin" and not Path(value).expanduser().is_absolute():
                candidate = base / value
                if candidate.exists():
                    target[key] = str(candidate)
        data = {**data, "target": target}
    return data


# ---------------------------------------------------------------------------------------------
# TOML output (commented)
# ---------------------------------------------------------------------------------------------
def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    text = str(value)
    if "\n" in text:
        if "'''" in text:
            raise SceneError("cannot write a multi-line string containing ''' to TOML")
        return "'''\n" + text.strip("\n") + "\n'''"
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def scene_to_toml(scene: Scene, *, comments: bool = True) -> str:
    """The scene as a TOML document (every key written; comments give units and choices)."""
    lines = ["# clisar scene: every key is optional; missing keys take the defaults shown here.", ""]

    def emit(obj, header: str):
        lines.append(f"[{header}]")
        doc = type(obj).__doc__
        if comments and doc and "\n" not in doc.strip():
            lines[-1] += f"  # {doc.strip()}"
        subtables = []
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                subtables.append((f.name, value))
                continue
            text = f"{f.name} = {_toml_value(value)}"
            if comments:
                note = f.metadata.get("doc", "")
                choices = f.metadata.get("choices")
                if choices:
                    note += " (" + " | ".join(c or '""' for c in choices) + ")"
                lines.append(f"# {note}")
            lines.append(text)
        lines.append("")
        for name, sub in subtables:
            emit(sub, f"{header}.{name}")

    lines.append("[scene]")
    for key in ("name", "seed", "device"):
        f = next(f for f in dataclasses.fields(Scene) if f.name == key)
        if comments:
            lines.append(f"# {f.metadata['doc']}")
        lines.append(f"{key} = {_toml_value(getattr(scene, key))}")
    lines.append("")
    for section in ("site", "radar", "target", "interval", "aperture", "noise", "motion", "imaging"):
        emit(getattr(scene, section), section)
    return "\n".join(lines).rstrip() + "\n"
