"""clisar: OpenCL-accelerated ISAR simulation of space targets and sparse imaging.

Public API (everything else is internal):

* devices and selection: :func:`devices`, :func:`get_device`, :class:`Device`, :class:`DeviceInfo`
* the echo engine: :func:`phase_sum`, :func:`echo_from_poses`, :data:`ACCURACY_BOUNDS`, :data:`C_M_S`
* errors: :class:`ClisarError` and its subclasses
"""

from .device import Device, DeviceInfo, devices, get_device
from .echo import ACCURACY_BOUNDS, C_M_S, echo_from_poses, phase_sum
from .errors import (
    ClisarError,
    ClisarTypeError,
    ClisarValueError,
    DeviceError,
    DeviceNotFoundError,
    KernelBuildError,
    PrecisionError,
)

__version__ = "0.1.0"

__all__ = [
    "ACCURACY_BOUNDS",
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
