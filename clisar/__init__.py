"""clisar: OpenCL-accelerated ISAR simulation of space targets and sparse imaging.

Public API (everything else is internal):

* devices and selection: :func:`devices`, :func:`get_device`, :class:`Device`, :class:`DeviceInfo`
* the echo engine: :func:`phase_sum`, :func:`echo_from_poses`, :data:`ACCURACY_BOUNDS`, :data:`C_M_S`
* sparse apertures: :func:`pulse_dropout_mask`, :func:`frequency_dropout_mask`, :func:`gap_mask`,
  :func:`beam_switching_mask`, :func:`as_mask`, :func:`observed_pulses` (module :mod:`clisar.aperture`)
* noise: :func:`awgn`, :func:`class_a_noise`, :func:`class_a_sample`, :func:`add_noise`,
  :func:`noise_power_for_snr` (module :mod:`clisar.noise`)
* orbits and sites: :class:`Satellite`, :class:`Site`, :func:`find_passes`, :func:`next_pass`,
  :func:`earth_occludes`, frames (module :mod:`clisar.orbit`)
* imaging geometry: :func:`cpi_poses`, :func:`turntable_poses`, :class:`Attitude`,
  :class:`CPIGeometry` (module :mod:`clisar.geometry`)
* targets: :class:`Target`, :func:`load_target`, :func:`extract_scatterers`, :func:`echo_inputs`,
  visibility models (module :mod:`clisar.target`); the built-in satellite :func:`satellite_mesh`
  (module :mod:`clisar.models`)
* scattering from a mesh: physical optics :func:`physical_optics_rcs`, :func:`facet_amplitudes`
  (module :mod:`clisar.optics`); shooting and bouncing rays with polarisation :func:`sbr_rcs`,
  :func:`sbr_scattering_centres` (module :mod:`clisar.sbr`)
* imaging: :func:`reconstruct` (rd, omp, admm, iadmm, fista, sbl, and plug-ins registered with
  :func:`register_method`) with :class:`ImagingResult`;
  metrics :func:`entropy`, :func:`contrast`, :func:`tbr`, :func:`nmse`, :func:`impulse_response`; FFT plans :func:`fft_plan`
* detection: the cell-averaging CFAR :func:`cfar_detect` with :class:`Detections`, scored against a
  truth map by :func:`detection_scores` (:class:`DetectionScores`: pd, false alarms) (module
  :mod:`clisar.detection`)
* end to end: :class:`Scene`, :func:`load_scene`, :func:`simulate`, :func:`image`, :func:`run`,
  :func:`write_outputs` (modules :mod:`clisar.scene`, :mod:`clisar.pipeline`, :mod:`clisar.report`)
* labelled data: :func:`open_run` reads a run's output folder as an ``xarray.Dataset``, as
  ``Simulation.to_xarray()`` and ``ImagingResult.to_xarray()`` give one; the data formats a run
  writes, ``output.formats`` (package :mod:`clisar.formats`; xarray and NetCDF need the extra
  ``clisar[netcdf]``, imported on first use)
* parameter sweeps on Dask: :func:`sweep`, :class:`SweepSpec`, :class:`SweepResult`, :func:`load_sweep`
  (package :mod:`clisar.sweeps`; imported on first use, as it loads dask.distributed)
* errors: :class:`ClisarError` and its subclasses
"""

from .aperture import as_mask, beam_switching_mask, frequency_dropout_mask, gap_mask, observed_pulses, pulse_dropout_mask
from .device import Device, DeviceInfo, devices, get_device
from .constants import C_M_S
from .echo import ACCURACY_BOUNDS, echo_from_poses, phase_sum
from .errors import (
    ClisarError,
    ClisarTypeError,
    ClisarValueError,
    DeviceError,
    DeviceNotFoundError,
    KernelBuildError,
    PrecisionError,
)
from .fft import FFTPlan, fft_plan
from .geometry import (
    Attitude,
    CPIGeometry,
    Migration,
    MigrationWarning,
    NoRotationError,
    cpi_poses,
    lvlh_rotations,
    turntable_poses,
    turntable_ranges_m,
)
from .noise import ClassASample, NoisyEcho, add_noise, awgn, class_a_noise, class_a_sample, noise_power_for_snr
from .link import LinkBudget, antenna_gain_db, noise_equivalent_rcs_m2, radar_snr_db
from .optics import facet_amplitudes, physical_optics_rcs
from .sbr import sbr_rcs, sbr_scattering_centres
from .imaging import (
    EstimationSettings,
    History,
    ImagingPlan,
    ImagingResult,
    ImagingResults,
    Method,
    MethodProblem,
    MotionEstimate,
    PenaltySettings,
    reconstruct,
    register_method,
)
from .metrics import ImpulseResponse, contrast, entropy, impulse_response, nmse, target_mask, tbr
from .detection import Detections, DetectionScores, cfar_alpha, cfar_detect, detection_scores, truth_targets
from .motion import MotionErrors, MotionHistory, apply_motion_errors, motion_history
from .models import export_model, satellite_mesh, satellite_parts, satellite_scene
from .orbit import (
    EarthOrientation,
    EpochWarning,
    NotVisibleError,
    Observation,
    Pass,
    PropagationError,
    Satellite,
    Site,
    TemeStates,
    TLEError,
    datetimes_from_jd,
    default_satellite,
    default_site,
    earth_occludes,
    find_passes,
    gmst82_rad,
    itrs_to_teme,
    julian_dates,
    load_tles,
    next_pass,
    teme_to_itrs,
)
from .target import (
    DEFAULT_RANGE_RESOLUTION_M,
    EchoInputs,
    MeshFileError,
    Scatterers,
    Target,
    TargetSummary,
    UnitsWarning,
    aspect_groups,
    available_ray_backends,
    backface_visible,
    echo_inputs,
    extract_scatterers,
    load_target,
    occlusion_visible,
    radar_directions_body,
    specular_amplitudes,
)
from .pipeline import MethodResult, RunResult, Simulation, image, run, simulate
from .report import write_outputs
from .formats.labelled import open_run
from .scene import DEFAULT_SCENE, Scene, SceneError, load_scene, scene_to_toml

from ._version import __version__  # noqa: E402  (the build reads it from _version.py)

# The sweep package imports dask.distributed (0.3 s): load it on first use only.
_SWEEP_NAMES = ("sweep", "SweepSpec", "SweepResult", "load_sweep")


def __getattr__(name):
    if name in _SWEEP_NAMES or name == "sweeps":
        import importlib

        sweeps = importlib.import_module(".sweeps", __name__)
        return sweeps if name == "sweeps" else getattr(sweeps, name)
    raise AttributeError(f"module 'clisar' has no attribute {name!r}")


__all__ = [
    "__version__",
    "MotionErrors",
    "MotionHistory",
    "apply_motion_errors",
    "motion_history",
    "LinkBudget",
    "antenna_gain_db",
    "noise_equivalent_rcs_m2",
    "radar_snr_db",
    "facet_amplitudes",
    "physical_optics_rcs",
    "sbr_rcs",
    "sbr_scattering_centres",
    "sweep",
    "SweepSpec",
    "SweepResult",
    "load_sweep",
    "FFTPlan",
    "fft_plan",
    "History",
    "ImagingResult",
    "ImagingPlan",
    "ImagingResults",
    "reconstruct",
    "register_method",
    "Method",
    "MethodProblem",
    "MotionEstimate",
    "PenaltySettings",
    "EstimationSettings",
    "contrast",
    "entropy",
    "impulse_response",
    "ImpulseResponse",
    "nmse",
    "target_mask",
    "tbr",
    "cfar_alpha",
    "cfar_detect",
    "Detections",
    "detection_scores",
    "DetectionScores",
    "truth_targets",
    "MethodResult",
    "RunResult",
    "Simulation",
    "image",
    "run",
    "simulate",
    "write_outputs",
    "open_run",
    "DEFAULT_SCENE",
    "Scene",
    "SceneError",
    "load_scene",
    "scene_to_toml",
    "export_model",
    "satellite_mesh",
    "satellite_parts",
    "satellite_scene",
    "DEFAULT_RANGE_RESOLUTION_M",
    "EchoInputs",
    "MeshFileError",
    "Scatterers",
    "Target",
    "TargetSummary",
    "UnitsWarning",
    "aspect_groups",
    "available_ray_backends",
    "backface_visible",
    "echo_inputs",
    "extract_scatterers",
    "load_target",
    "occlusion_visible",
    "radar_directions_body",
    "specular_amplitudes",
    "Attitude",
    "CPIGeometry",
    "Migration",
    "MigrationWarning",
    "NoRotationError",
    "cpi_poses",
    "lvlh_rotations",
    "turntable_poses",
    "turntable_ranges_m",
    "EarthOrientation",
    "EpochWarning",
    "NotVisibleError",
    "Observation",
    "Pass",
    "PropagationError",
    "Satellite",
    "Site",
    "TemeStates",
    "TLEError",
    "datetimes_from_jd",
    "default_satellite",
    "default_site",
    "earth_occludes",
    "find_passes",
    "gmst82_rad",
    "itrs_to_teme",
    "julian_dates",
    "load_tles",
    "next_pass",
    "teme_to_itrs",
    "ACCURACY_BOUNDS",
    "ClassASample",
    "NoisyEcho",
    "add_noise",
    "as_mask",
    "awgn",
    "beam_switching_mask",
    "class_a_noise",
    "class_a_sample",
    "frequency_dropout_mask",
    "gap_mask",
    "noise_power_for_snr",
    "observed_pulses",
    "pulse_dropout_mask",
    "C_M_S",
    "ClisarError",
    "ClisarTypeError",
    "ClisarValueError",
    "Device",
    "DeviceError",
    "DeviceInfo",
    "DeviceNotFoundError",
    "KernelBuildError",
    "PrecisionError",
    "devices",
    "echo_from_poses",
    "get_device",
    "phase_sum",
]
