"""What a scene will need before it runs: peak host memory, the largest device buffer and the
bytes of its output files, so that a scene too large for this machine is refused in a second,
naming the keys that drive it, instead of failing after minutes of work.

The estimate counts the arrays each stage keeps and the largest transient of any stage (bytes;
M frequencies, N pulses, K scatterers, c the complex item size: 8 in single, 16 in double):

* geometry: about 200·N (poses, line of sight, per-pulse ranges);
* echo: the clean, observed and noisy echoes 3·c·M·N, the mask M·N, the truth map 8·M·N;
* visibility: (1 + 8)·N·K for ``visibility = "occlusion"`` (the per-pulse mask and amplitudes),
  32·N·K for ``amplitude = "physical_optics"`` (complex per-pulse amplitudes and their device copy);
  for ``amplitude = "sbr"`` the same for its K centres (estimated as the mesh's area over the
  cube c/(8B) squared, per bounce) and one band of rays, 320 bytes a ray: an aspect of more rays
  than :func:`sbr_band_rays` allows is traced band by band, never refused for its ray count;
* imaging, per method in turn: the problem (data, mask, the complex128 back-projection)
  (c + 1 + 16)·M·N and the solver's buffers (six to eight of c·M·N); every method's image and
  full-aperture reference stay, 2·c·M·N each;
* outputs: the data files are built in memory, about one copy of the arrays per format of
  ``output.formats`` (two by default: data.npz and data.mat).

The estimate is deliberately generous (it ignores that some of these never coexist), so a
refused scene is truly too large; :func:`check` compares it with a fraction (default 0.8,
``CLISAR_MEMORY_FRACTION``) of the memory available now.
"""

from __future__ import annotations

import dataclasses
import os

from .errors import ClisarValueError

__all__ = ["Resources", "ResourceError", "estimate", "check", "available_memory", "sbr_band_rays", "size_text",
           "DEFAULT_FRACTION"]

DEFAULT_FRACTION = 0.8
_GIB = 2.0**30


class ResourceError(ClisarValueError):
    """A scene needs more memory or disk than this machine offers (the message says how much)."""


def _size(n: float) -> str:
    return f"{n / _GIB:.2f} GiB" if n >= 0.1 * _GIB else f"{n / 2**20:.1f} MiB"


def size_text(n: float) -> str:
    """``n`` bytes as the dry run prints them (MiB, or GiB from a tenth of one)."""
    return _size(n)


@dataclasses.dataclass
class Resources:
    """``parts``: {what: (bytes, the scene keys that drive it)}; ``peak_bytes`` their sum;
    ``largest_buffer_bytes``: the largest single device allocation; ``output_bytes``: the data
    files and figures on disk."""

    parts: dict
    peak_bytes: int
    largest_buffer_bytes: int
    output_bytes: int

    def lines(self) -> list:
        width = max(len(k) for k in self.parts)
        out = [f"  {k:<{width}}  {_size(b):>10}   ({keys})" for k, (b, keys) in self.parts.items()]
        out.append(f"  {'total (estimate)':<{width}}  {_size(self.peak_bytes):>10}")
        out.append(f"  largest device buffer {_size(self.largest_buffer_bytes)}; output files about {_size(self.output_bytes)}")
        return out


def sbr_band_rays(fraction=None) -> int:
    """Rays ``target.amplitude = "sbr"`` traces and sums at once: a tenth of ``fraction`` of the
    available memory at 320 bytes a ray, within [2¹⁹, 2²³] (the tracer's launches are 2¹⁹ rays)."""
    avail = available_memory()
    if avail is None:
        return 1 << 22
    return int(min(1 << 23, max(1 << 19, 0.1 * _fraction(fraction) * avail // 320)))


def estimate(scene, n_scatterers: int, *, sbr_rays: int = 0, sbr_centres: int = 0) -> Resources:
    """The :class:`Resources` of ``scene`` with ``n_scatterers`` point scatterers (with
    ``target.amplitude = "sbr"``: ``sbr_rays`` rays per aspect, about ``sbr_centres`` centres)."""
    m, n, k = scene.radar.n_freqs, scene.radar.n_pulses, int(n_scatterers)
    c = 16 if scene.radar.precision == "double" else 8
    mn = m * n
    methods = list(scene.imaging.methods)
    robust = any(scene.imaging.settings(x).get("loss", "l2") in ("lad", "huber") for x in methods)
    grid = "radar.n_freqs × radar.n_pulses"
    parts = {
        "geometry": (200 * n, "radar.n_pulses"),
        "echo (clean, observed, noisy), mask, truth map": ((3 * c + 1 + 8) * mn, grid + ", radar.precision"),
    }
    if scene.target.amplitude == "physical_optics":
        parts["per-pulse physical-optics amplitudes"] = (32 * n * k, "radar.n_pulses × facets (target.model), "
                                                                      "target.amplitude")
    if scene.target.amplitude == "sbr":
        band = min(int(sbr_rays), sbr_band_rays())
        parts["SBR rays traced at once (one band)"] = (320 * band, "target.rays_per_wavelength, target.model")
        parts["per-pulse SBR centre amplitudes"] = (32 * n * int(sbr_centres), "radar.n_pulses × centres "
                                                    "(target.model, radar.bandwidth_hz, target.max_bounces)")
    elif scene.target.visibility == "occlusion":
        parts["per-pulse visibility (occlusion)"] = (9 * n * k, "radar.n_pulses × scatterers (target.scatterers, "
                                                                "target.spacing_m), target.visibility")
    buffers = (8 if robust else 6) * c + 1
    parts["imaging, one method at a time"] = ((c + 1 + 16 + buffers) * mn, grid + (", robust losses" if robust else ""))
    # radar.polarization = "full": every method on each channel of imaging.channels
    images = len(methods) * (len(scene.imaging.channels) if scene.radar.polarization == "full" else 1)
    parts[f"images and references of {len(methods)} methods"] = (2 * c * mn * images, grid + ", imaging.methods")
    arrays = (3 * c + 1 + 8 + 2 * c * len(methods)) * mn + 200 * n + 24 * k
    n_formats = len(set(scene.output.formats))  # each data file holds about every array once
    parts["data files built in memory"] = (n_formats * arrays, grid + ", imaging.methods, output.formats")
    peak = sum(b for b, _ in parts.values())
    return Resources(parts=parts, peak_bytes=int(peak), largest_buffer_bytes=int(c * mn),
                     output_bytes=int(n_formats * arrays + (2 + len(methods)) * 2**20))


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation now (Linux: MemAvailable), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def _fraction(fraction) -> float:
    if fraction is None:
        text = os.environ.get("CLISAR_MEMORY_FRACTION", "")
        if not text:
            return DEFAULT_FRACTION
        try:
            fraction = float(text)
        except ValueError:
            raise ClisarValueError(f"CLISAR_MEMORY_FRACTION: expected a number in (0, 1], got {text!r}") from None
        name = "CLISAR_MEMORY_FRACTION"
    else:
        name = "memory_fraction"
    if not 0 < fraction <= 1:
        raise ClisarValueError(f"{name}: expected a fraction of the available memory in (0, 1], got {fraction!r}")
    return float(fraction)


def check(res: Resources, *, device=None, fraction=None) -> None:
    """Raise :class:`ResourceError` when ``res`` exceeds ``fraction`` of the available memory
    or the device's largest allocation; the message lists the estimate and its keys."""
    frac = _fraction(fraction)
    avail = available_memory()
    problems = []
    if avail is not None and res.peak_bytes > frac * avail:
        problems.append(f"about {_size(res.peak_bytes)} of memory, more than {frac:.0%} of the {_size(avail)} available")
    if device is not None:
        info = device.info
        if res.largest_buffer_bytes > info.max_alloc_bytes:
            problems.append(f"a device buffer of {_size(res.largest_buffer_bytes)}, more than the "
                            f"{_size(info.max_alloc_bytes)} {info.name} can allocate at once")
    if problems:
        top = sorted(res.parts.items(), key=lambda kv: -kv[1][0])[:2]
        drivers = "; ".join(f"{what}: {keys}" for what, (_, keys) in top)
        raise ResourceError("scene: this scene needs " + " and ".join(problems) + ". Estimate:\n" + "\n".join(res.lines())
                            + f"\nThe largest parts are driven by {drivers}: reduce them (e.g. radar.n_pulses, "
                            "radar.n_freqs, fewer imaging.methods), or allow more with CLISAR_MEMORY_FRACTION")
