"""Scene descriptions: TOML files and the equivalent dataclasses, validated with clear errors.

A scene says everything a run needs: the radar site, the radar, the target (orbit or turntable,
mesh, scatterers, visibility, attitude), the imaging interval, the sparse aperture, the noise,
the imaging methods and the data files to write, plus device and seed. :func:`load_scene` reads
a TOML file, :func:`scene_to_toml` writes one (commented), :data:`DEFAULT_SCENE` is what
``clisar demo`` runs.

Optional values are written as ``""`` (strings) or ``0`` (numbers) in TOML, which has no null;
each field's comment says what the empty value means.

The package's modules:

- :mod:`~clisar.scene.specs`: the dataclasses (:class:`Scene` and its tables), the imaging-method
  labels, :data:`DEFAULT_SCENE`, and :func:`scene_from_dict` / :func:`scene_to_dict`;
- :mod:`~clisar.scene.validation`: each value checked against its field, and the cross-field
  checks (TLE, motion, mesh hash, image formation, output formats); :func:`rekeyed`;
- :mod:`~clisar.scene.files`: TOML in and out (:func:`load_scene`, :func:`scene_to_toml`,
  :func:`read_toml`) and :func:`portable_scene`;
- :mod:`~clisar.scene.presets`: :data:`PRESETS` and :func:`preset_scene`.

:class:`SceneError` is defined in :mod:`clisar.errors` and re-exported here.
"""

from __future__ import annotations

from ..errors import SceneError
from .files import load_scene, portable_scene, read_toml, resolve_paths, scene_to_toml, toml_value
from .presets import PRESETS, preset_scene
from .specs import (DEFAULT_SCENE, IMAGING_METHODS, LAM_RULES, METHOD_LABELS, ApertureSpec, ImagingSpec, IntervalSpec,
                    MethodSpec, MotionSpec, NoiseSpec, OutputSpec, RadarSpec, Scene, SiteSpec, TargetSpec, method_label,
                    scene_from_dict, scene_to_dict)
from .validation import rekeyed

__all__ = ["Scene", "SiteSpec", "RadarSpec", "TargetSpec", "IntervalSpec", "ApertureSpec", "NoiseSpec",
           "ImagingSpec", "MethodSpec", "OutputSpec", "SceneError", "DEFAULT_SCENE", "load_scene", "scene_from_dict",
           "scene_to_dict", "scene_to_toml", "portable_scene", "PRESETS", "preset_scene", "IMAGING_METHODS", "METHOD_LABELS", "method_label", "rekeyed"]
