"""Targets: CAD meshes → point scatterers (body-frame offsets, normals, amplitudes), and which
scatterers each pulse sees.

Three steps, each a plain function over plain data:

1. :class:`Target` — a mesh loaded with trimesh (STL, OBJ, PLY, OFF, GLB/GLTF) or the built-in
   satellite (:mod:`clisar.models`), in metres, with the body-frame origin at the centre of
   mass, the bounding-box centre or a given point. The parts of a multi-mesh file stay one
   target; :meth:`Target.summary` reports extent, faces and area.
2. :func:`extract_scatterers` → :class:`Scatterers` in one of :data:`MODES` with one of
   :data:`AMPLITUDE_MODELS`.
3. :func:`echo_inputs` → the arrays ``clisar.echo_from_poses`` takes, with the visibility of
   :data:`VISIBILITIES` applied: ``"none"``; ``"backface"`` (normals go to the echo engine,
   which culls on the device); ``"occlusion"`` (rays cast with trimesh against the mesh on a set
   of aspects across the CPI, applied per pulse as (N, K) amplitudes, face normals tested
   exactly per pulse).

Frames and conventions (the same as the echo engine): ``los_m[n]`` is the vector from the radar
to the target reference point (the body origin) and ``rotations[n]`` maps body to that frame,
so scatterer k is at ``los_m[n] + rotations[n] @ offsets_m[k]`` from the radar. The unit
vector from the body origin towards the radar, in the body frame, is
``u[n] = −rotations[n]ᵀ·los_m[n] / |los_m[n]|`` (:func:`radar_directions_body`). A normal faces
the radar when ``n̂ · (rotations[n]ᵀ·los_m[n] + offset) < 0``.

Occlusion accuracy versus cost. Each aspect casts one ray per scatterer that some pulse of it
sees face-on, towards the radar's true position (so near-field parallax is exact); a pulse takes
the shadows of the aspect nearest to its own (every pulse is within ``aspect_step_deg`` of it),
so a shadow edge at lever arm L from its occluder moves by at most L·step (10 m × 0.5° ≈ 9 cm,
about one contour spacing at 0.15 m range resolution). ``aspect_step_deg=0`` casts for every
pulse. Measured (``bench/target.py``, 256 pulses over 4°, 2-core Xeon): against the exact
per-pulse answer, ~1e-4 of the (pulse, scatterer) visibilities differ at 0.5° and ~1e-3 at 2°.
Backends: ``"embree"`` (Intel Embree through the optional ``embreex`` package, float32
geometry) casts 0.3–6 M rays/s and is used when installed; trimesh's ``"triangle"`` caster
(float64, needs ``rtree``) tests every triangle inside each ray's bounding box and manages only
0.3–8 k rays/s on the same cases (the 100k-face torus at step 0.5°: 0.06 s with embree, 160 s
without). Both gave identical visibilities there. Ray origins are lifted off their own surface
by 1e-5 of the model's diagonal (≥ 10 µm); an occluder closer to a scatterer than that is missed.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import warnings
from typing import TYPE_CHECKING

import numpy as np

from ._lazy import LazyModule
from .errors import ClisarError, ClisarTypeError, ClisarValueError

trimesh = LazyModule("trimesh")  # imported on first use: most commands never touch a mesh

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy.typing as npt

    # what Target.from_mesh (and load_target) take: one mesh, a scene, a point cloud, or parts
    _MeshLike = (trimesh.Trimesh | trimesh.Scene | trimesh.PointCloud | Sequence[trimesh.Trimesh]
                 | dict[str, trimesh.Trimesh])

__all__ = [
    "AMPLITUDE_MODELS",
    "DEFAULT_RANGE_RESOLUTION_M",
    "EchoInputs",
    "MESH_FORMATS",
    "MODES",
    "MeshFileError",
    "RAY_BACKENDS",
    "Scatterers",
    "Target",
    "TargetSummary",
    "UnitsWarning",
    "VISIBILITIES",
    "aspect_groups",
    "available_ray_backends",
    "backface_visible",
    "echo_inputs",
    "extract_scatterers",
    "load_target",
    "occlusion_visible",
    "radar_directions_body",
    "specular_amplitudes",
]

#: Mesh file formats read through trimesh (by file extension or ``file_type=``).
MESH_FORMATS = ("stl", "obj", "ply", "off", "glb", "gltf")
#: Scatterer extraction modes.
MODES = ("vertices", "edges", "surface", "facets")
#: Amplitude models.
AMPLITUDE_MODELS = ("uniform", "area", "specular")
#: Visibility models.
VISIBILITIES = ("none", "backface", "occlusion")
#: Ray-casting backends for ``visibility="occlusion"`` ("auto" picks embree when installed).
RAY_BACKENDS = ("auto", "embree", "triangle")
#: Range resolution assumed when neither ``spacing_m`` nor ``range_resolution_m`` is given:
#: c/(2B) at B = 1 GHz. Contours are then sampled every 0.075 m. Pass the radar's own value.
DEFAULT_RANGE_RESOLUTION_M = 0.15

_ORIGINS = ("mass", "bbox", "file")
_SIZE_WARN_M = (0.01, 1000.0)  # extents outside this suggest a units mistake
# Host bytes per scatterer while extracting: stored fields (~80 B) plus sampling temporaries.
_BYTES_PER_SCATTERER = 200
_RAY_CHUNK = 1 << 17  # rays per backend call: bounds the candidate arrays of the numpy backend
_GIB = 1024.0**3


class MeshFileError(ClisarError, OSError):
    """A mesh file is missing, not a file, or could not be parsed."""


class UnitsWarning(UserWarning):
    """The model's size suggests its coordinates are not in metres (see ``scale=``)."""


# ---------------------------------------------------------------------------------------------
# targets
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TargetSummary:
    """What a :class:`Target` holds, in the body frame (metres)."""

    name: str
    parts: tuple[str, ...]
    n_vertices: int
    n_faces: int
    extent_m: tuple[float, float, float]  # bounding-box size along x, y, z
    bounds_m: tuple[tuple[float, ...], tuple[float, ...]]  # (min xyz, max xyz)
    area_m2: float
    volume_m3: float | None  # None unless every part is closed
    origin: str  # "mass" (centre of mass), "centroid" (area centroid), "bbox", "file", "point"
    origin_m: tuple[float, float, float]  # the scaled file point now at the body origin
    scale: float

    def describe(self) -> str:
        """A few lines for people."""
        ex = " × ".join(f"{e:.3f}" for e in self.extent_m)
        vol = "open surface" if self.volume_m3 is None else f"{self.volume_m3:.4g} m³ enclosed"
        kind = f"{self.n_faces} faces, {self.n_vertices} vertices" if self.n_faces else f"{self.n_vertices} points (no faces)"
        lines = [
            f"target {self.name!r}: {len(self.parts)} part(s), {kind}",
            f"  extent {ex} m, surface area {self.area_m2:.4g} m², {vol}",
            f"  origin: {self.origin} (file point {tuple(round(v, 6) for v in self.origin_m)} m after scale={self.scale:g})",
        ]
        if len(self.parts) > 1:
            lines.append("  parts: " + ", ".join(self.parts))
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True, eq=False)
class Target:
    """A rigid target in its body frame, metres.

    Build with :meth:`from_file`, :meth:`from_mesh` or :meth:`builtin`. ``mesh`` holds every
    part's triangles concatenated (parts are not welded together); ``face_part[f]`` names the
    part of face f. A file with points but no faces gives a point-cloud target: ``mesh`` is
    None and ``points_m`` holds the points (only ``mode="vertices"`` applies, without normals).
    """

    mesh: trimesh.Trimesh | None
    points_m: np.ndarray | None
    part_names: tuple[str, ...]
    face_part: np.ndarray  # (F,) int, or (P,) for point clouds
    name: str
    scale: float
    origin: str
    origin_m: np.ndarray  # (3,)
    closed: bool = False  # every part is a closed, consistently wound volume
    _cache: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    # -- constructors ------------------------------------------------------------------------
    def rotated(self, rotation: npt.ArrayLike) -> "Target":
        """This target turned about its body origin: every point p becomes ``rotation @ p``
        (a proper rotation, (3, 3)). Turning the body is how a pose relative to the attitude
        frame is given (``target.orientation_deg`` in a scene)."""
        r = np.asarray(rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)) or np.abs(r.T @ r - np.eye(3)).max() > 1e-9 or np.linalg.det(r) < 0:
            raise ClisarValueError(f"rotation: expected a proper 3 × 3 rotation matrix, got {np.round(r, 6).tolist()}")
        mesh, pts = None, None
        if self.mesh is not None:
            mesh = self.mesh.copy()
            t = np.eye(4)
            t[:3, :3] = r
            mesh.apply_transform(t)
        else:
            pts = self.points_m @ r.T
            pts.flags.writeable = False
        return dataclasses.replace(self, mesh=mesh, points_m=pts)

    @classmethod
    def from_file(cls, path: os.PathLike | str, *, scale: float = 1.0, origin: str | npt.ArrayLike = "mass",
                  file_type: str | None = None) -> "Target":
        """Load a mesh file (one of :data:`MESH_FORMATS`); every mesh in it becomes a part.

        Parameters
        ----------
        path : str or os.PathLike
        scale : float > 0
            Multiplies the file's coordinates to get metres (0.001 for millimetre CAD).
        origin : "mass" | "bbox" | "file" | (3,) float64
            Body-frame origin: centre of mass (uniform density; the area centroid when some part
            is not closed), bounding-box centre, the file's own origin, or a point given in
            metres in the scaled file frame.
        file_type : str or None
            Format override when the extension does not tell it.
        """
        path_s = os.fspath(path)
        ext = (file_type or os.path.splitext(path_s)[1].lstrip(".")).lower()
        if ext not in MESH_FORMATS:
            raise ClisarValueError(
                f"path: unsupported mesh format {ext or 'without extension'!r} for {path_s!r}; expected one of "
                f"{', '.join(MESH_FORMATS)} (or give file_type=)")
        if not os.path.exists(path_s):
            raise MeshFileError(f"path: mesh file {path_s!r} does not exist")
        if not os.path.isfile(path_s):
            raise MeshFileError(f"path: {path_s!r} is not a file")
        try:
            with open(path_s, "rb") as fh:
                fh.read(1)
            # unprocessed, so that nothing the file holds is dropped before it is checked
            scene = trimesh.load_scene(path_s, file_type=ext, process=False)
        except OSError as exc:
            raise MeshFileError(f"path: cannot read {path_s!r} (or a file it refers to): {exc}") from exc
        except ModuleNotFoundError as exc:
            raise MeshFileError(f"path: reading {ext.upper()} files needs the Python package {exc.name!r}, which is "
                                f"not installed: pip install {exc.name}") from exc
        except Exception as exc:  # parsers raise anything from ValueError to KeyError
            raise MeshFileError(f"path: {path_s!r} is a corrupt or unsupported {ext.upper()} mesh (reading it as "
                                f"{ext.upper()} failed: {type(exc).__name__}: {exc})") from exc
        name = os.path.basename(path_s)
        parts = _scene_parts(scene, name)
        if not any(len(getattr(g, "vertices", ())) for _, g in parts):
            raise MeshFileError(f"path: {path_s!r} holds no triangles and no points: a corrupt or unsupported "
                                f"{ext.upper()} mesh (read as {ext.upper()})")
        for pname, g in parts:
            _check_raw_part(g, f"{path_s!r}" + (f" (part {pname!r})" if len(parts) > 1 else ""))
            if isinstance(g, trimesh.Trimesh):
                g.merge_vertices()  # what loading with processing does, now that nothing is dropped
        return cls._build(parts, scale=scale, origin=origin, name=name, source=repr(path_s))

    @classmethod
    def from_mesh(cls, mesh: _MeshLike, *, scale: float = 1.0, origin: str | npt.ArrayLike = "mass",
                  name: str = "mesh") -> "Target":
        """A target from a trimesh.Trimesh, trimesh.Scene, trimesh.PointCloud, a sequence of
        Trimesh, or a dict name → Trimesh (the input is copied, never modified)."""
        if isinstance(mesh, trimesh.Scene):
            parts = _scene_parts(mesh, name)
        elif isinstance(mesh, (trimesh.Trimesh, trimesh.PointCloud)):
            parts = [(name, mesh)]
        elif isinstance(mesh, dict):
            parts = list(mesh.items())
        elif isinstance(mesh, (list, tuple)):
            parts = [(f"{name}{i}", g) for i, g in enumerate(mesh)]
        else:
            raise ClisarTypeError(
                f"mesh: expected a trimesh.Trimesh, Scene, PointCloud, list or dict of meshes, got {type(mesh).__name__}; "
                f"load files with Target.from_file")
        for pname, g in parts:
            if not isinstance(g, (trimesh.Trimesh, trimesh.PointCloud)):
                raise ClisarTypeError(f"mesh: part {pname!r} is a {type(g).__name__}; expected trimesh.Trimesh or PointCloud")
        return cls._build(parts, scale=scale, origin=origin, name=name, source=f"mesh {name!r}")

    @classmethod
    def builtin(cls, *, origin: str | npt.ArrayLike = "mass", panel_tilt_deg: float = 0.0,
                sections: int = 24) -> "Target":
        """The built-in satellite of :mod:`clisar.models` (~13.6 m across), the default target."""
        from .models import satellite_parts

        parts = list(satellite_parts(panel_tilt_deg=panel_tilt_deg, sections=sections).items())
        return cls._build(parts, scale=1.0, origin=origin, name="builtin-satellite", source="the built-in satellite")

    @classmethod
    def _build(cls, parts, *, scale, origin, name, source) -> "Target":
        scale = _positive_float("scale", scale)
        meshes, clouds, names_m, names_c = [], [], [], []
        for pname, g in parts:
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                m = g.copy()
                m.apply_scale(scale)
                m.update_faces(m.nondegenerate_faces())  # zero-area triangles have no normal
                m.remove_unreferenced_vertices()
                if not len(m.faces):
                    continue
                if m.is_watertight and (not m.is_winding_consistent or m.volume < 0):
                    m.fix_normals()  # closed parts: consistent, outward winding
                meshes.append(m)
                names_m.append(str(pname))
            elif len(getattr(g, "vertices", ())):
                clouds.append(np.asarray(g.vertices, np.float64) * scale)
                names_c.append(str(pname))
        if not meshes and not clouds:
            raise ClisarValueError(f"mesh: {source} is empty: it holds no triangles and no points; expected a mesh with faces")
        if meshes and clouds:
            warnings.warn(f"{source}: {len(clouds)} point-only part(s) ({', '.join(names_c)}) ignored next to "
                          f"{len(meshes)} mesh part(s)", UserWarning, stacklevel=3)
        if meshes:
            mesh = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
            face_part = np.repeat(np.arange(len(meshes)), [len(m.faces) for m in meshes])
            verts = mesh.vertices
            closed = all(m.is_volume for m in meshes)
        else:
            mesh = None
            pts = np.vstack(clouds)
            face_part = np.repeat(np.arange(len(clouds)), [len(c) for c in clouds])
            verts, closed, names_m = pts, False, names_c
        extent = np.ptp(verts, axis=0)
        size = float(extent.max())
        if not np.all(np.isfinite(verts)):
            raise ClisarValueError(f"mesh: {source} has non-finite vertex coordinates")
        if size > _SIZE_WARN_M[1] or size < _SIZE_WARN_M[0]:
            hint = ("if its units are millimetres pass scale=0.001 (inches: 0.0254)" if size > _SIZE_WARN_M[1]
                    else "if its units are kilometres pass scale=1000")
            warnings.warn(f"{source} spans {size:.4g} m after scale={scale:g}, outside {_SIZE_WARN_M[0]:g}–{_SIZE_WARN_M[1]:g} m: "
                          f"this suggests a units mistake; {hint}", UnitsWarning, stacklevel=3)
        if isinstance(origin, str):
            if origin not in _ORIGINS:
                raise ClisarValueError(f"origin: expected one of {', '.join(map(repr, _ORIGINS))} or a point (3,) in metres, got {origin!r}")
            if origin == "mass":
                if mesh is not None and closed:
                    point, kind = np.asarray(mesh.center_mass, np.float64), "mass"
                elif mesh is not None:
                    point, kind = np.asarray(mesh.centroid, np.float64), "centroid"  # area centroid of open surfaces
                else:
                    point, kind = verts.mean(axis=0), "centroid"
            elif origin == "bbox":
                point, kind = 0.5 * (verts.min(axis=0) + verts.max(axis=0)), "bbox"
            else:
                point, kind = np.zeros(3), "file"
        else:
            point = np.asarray(origin)
            if point.shape != (3,) or not np.issubdtype(point.dtype, np.number) or not np.all(np.isfinite(point)):
                raise ClisarValueError(f"origin: expected 'mass', 'bbox', 'file' or a finite point of shape (3,) in metres, got {origin!r}")
            point, kind = point.astype(np.float64), "point"
        if mesh is not None:
            mesh.apply_translation(-point)
            pts_out = None
        else:
            pts_out = verts - point
            pts_out.flags.writeable = False
        face_part.flags.writeable = False
        return cls(mesh=mesh, points_m=pts_out, part_names=tuple(names_m), face_part=face_part, name=str(name),
                   scale=scale, origin=kind, origin_m=point, closed=bool(closed))

    # -- queries -----------------------------------------------------------------------------
    def summary(self) -> TargetSummary:
        """Extent, faces, area and origin of the target."""
        if self.mesh is not None:
            b = self.mesh.bounds
            nv, nf, area = len(self.mesh.vertices), len(self.mesh.faces), float(self.mesh.area)
            vol = float(self.mesh.volume) if self.closed else None
        else:
            b = np.array([self.points_m.min(axis=0), self.points_m.max(axis=0)])
            nv, nf, area, vol = len(self.points_m), 0, 0.0, None
        return TargetSummary(name=self.name, parts=self.part_names, n_vertices=nv, n_faces=nf,
                             extent_m=tuple(float(v) for v in b[1] - b[0]),
                             bounds_m=(tuple(float(v) for v in b[0]), tuple(float(v) for v in b[1])),
                             area_m2=area, volume_m3=vol, origin=self.origin,
                             origin_m=tuple(float(v) for v in self.origin_m), scale=self.scale)

    def scatterers(self, mode: str = "edges", **kwargs) -> "Scatterers":
        """Shorthand for :func:`extract_scatterers` (self, mode, ...)."""
        return extract_scatterers(self, mode, **kwargs)


def load_target(source: str | os.PathLike | _MeshLike | None = None, *, scale: float = 1.0,
                origin: str | npt.ArrayLike = "mass", file_type: str | None = None) -> Target:
    """The built-in satellite (``source`` None or ``"builtin"``), a mesh file path, or a trimesh object."""
    if source is None or (isinstance(source, str) and source == "builtin"):
        if scale != 1.0:
            raise ClisarValueError(f"scale: the built-in satellite is already in metres; expected scale=1, got {scale!r}")
        return Target.builtin(origin=origin)
    if isinstance(source, (str, os.PathLike)):
        return Target.from_file(source, scale=scale, origin=origin, file_type=file_type)
    return Target.from_mesh(source, scale=scale, origin=origin)


def _check_raw_part(g, where: str) -> None:
    """A mesh part as the file holds it: finite vertices, faces that index them, no zero-area
    faces (trimesh's processing would drop those silently, and with them the faces around a
    non-finite vertex)."""
    v = np.asarray(g.vertices, np.float64)
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise MeshFileError(f"path: {where} has {bad.size} vertices with non-finite coordinates (first: vertex "
                            f"{int(bad[0]) + 1} = {v[bad[0]].tolist()}); fix the mesh in its editor")
    if not isinstance(g, trimesh.Trimesh) or not len(g.faces):
        return
    f = np.asarray(g.faces)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshFileError(f"path: {where} has faces that refer to vertices it does not hold (indices {int(f.min())}–"
                            f"{int(f.max())} for {len(v)} vertices)")
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = float(np.ptp(v, axis=0).max()) or 1.0
    flat = np.flatnonzero(area2 <= 1e-12 * scale * scale)
    if flat.size:
        raise MeshFileError(f"path: {where} has {flat.size} degenerate (zero-area) faces of {len(f)} (first: face "
                            f"{int(flat[0]) + 1}); they have no normal and no area: remove them in the mesh editor "
                            "(or with trimesh: mesh.update_faces(mesh.nondegenerate_faces()); mesh.export(...))")


def _scene_parts(scene: trimesh.Scene, default_name: str):
    """(name, geometry) for each mesh or point cloud of a scene, node transforms applied."""
    out, skipped = [], []
    for i, g in enumerate(scene.dump()):
        nm = str(g.metadata.get("name") or f"{default_name}:{i}")
        if isinstance(g, (trimesh.Trimesh, trimesh.PointCloud)):
            out.append((nm, g))
        else:
            skipped.append(f"{nm} ({type(g).__name__})")
    if skipped:
        warnings.warn(f"{default_name}: ignored geometry that is neither a mesh nor a point cloud: {', '.join(skipped)}",
                      UserWarning, stacklevel=4)
    return out


# ---------------------------------------------------------------------------------------------
# scatterers
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Scatterers:
    """K point scatterers of a rigid body, body frame.

    Attributes
    ----------
    offsets_m : (K, 3) float64
        Positions relative to the body origin, metres.
    amplitudes : (K,) float64 or complex128
        Coefficients; with ``amplitude_model="specular"`` the base of the per-pulse lobe.
    normals : (K, 3) float64 unit vectors, or None
        Outward normals; ``normal_kind`` says which: ``"face"`` (facets, surface samples, or
        normals given with points), ``"vertex"`` (trimesh's vertex normal) or ``"edge"`` (the
        bisector of the two faces' normals). A vertex or edge is really seen when *any* adjacent
        face turns towards the radar; one normal's half-space is narrower (a cube edge: 180° of
        the 270° it is seen over), so ``visibility="backface"`` drops such scatterers near
        grazing incidence. ``visibility="occlusion"`` decides them by ray casting instead,
        which is exact.
    area_m2 : (K,) float64 or None
        Surface each scatterer stands for (edges: represented length × spacing; vertices: a
        third of the adjacent faces' area). None for point clouds.
    face_index, part_index : (K,) int64 or None
        A mesh face each scatterer lies on, and that face's part.
    specular_exponent : float or None
        n of the ``max(0, −n̂·l̂)ⁿ`` lobe when ``amplitude_model="specular"``.
    """

    offsets_m: np.ndarray
    amplitudes: np.ndarray
    normals: np.ndarray | None = None
    area_m2: np.ndarray | None = None
    face_index: np.ndarray | None = None
    part_index: np.ndarray | None = None
    normal_kind: str | None = None
    mode: str = "points"
    amplitude_model: str = "uniform"
    specular_exponent: float | None = None
    spacing_m: float | None = None
    density_per_m2: float | None = None
    seed: int | None = None
    part_names: tuple[str, ...] = ()

    def __post_init__(self):
        off = np.asarray(self.offsets_m)
        if off.dtype != np.float64 or off.ndim != 2 or off.shape[1] != 3 or not np.all(np.isfinite(off)):
            raise ClisarValueError(f"offsets_m: expected a finite float64 array of shape (K, 3), got shape {off.shape} dtype {off.dtype}")
        k = off.shape[0]
        amp = np.asarray(self.amplitudes)
        if amp.shape != (k,) or not (np.issubdtype(amp.dtype, np.floating) or np.issubdtype(amp.dtype, np.complexfloating)) \
                or not np.all(np.isfinite(amp)):
            raise ClisarValueError(f"amplitudes: expected finite real or complex values of shape ({k},), got shape {amp.shape} dtype {amp.dtype}")
        if self.normals is not None:
            nrm = np.asarray(self.normals)
            if nrm.shape != (k, 3) or nrm.dtype != np.float64 or not np.all(np.isfinite(nrm)) or \
                    (k and np.abs(np.linalg.norm(nrm, axis=1) - 1.0).max() > 1e-9):
                raise ClisarValueError(f"normals: expected float64 unit vectors of shape ({k}, 3), got shape {nrm.shape} dtype {nrm.dtype}")
        if (self.normals is None) != (self.normal_kind is None) or self.normal_kind not in (None, "face", "vertex", "edge"):
            raise ClisarValueError(f"normal_kind: expected None without normals, else 'face', 'vertex' or 'edge'; got {self.normal_kind!r}")
        if self.area_m2 is not None:
            ar = np.asarray(self.area_m2)
            if ar.shape != (k,) or not np.all(ar >= 0):
                raise ClisarValueError(f"area_m2: expected ({k},) values >= 0, got shape {ar.shape}")
        if self.specular_exponent is not None:
            _positive_float("specular_exponent", self.specular_exponent)
            if self.normals is None:
                raise ClisarValueError("specular_exponent: the specular lobe needs normals; got normals=None")
        for f in ("offsets_m", "amplitudes", "normals", "area_m2", "face_index", "part_index"):
            v = getattr(self, f)
            if v is not None:
                v = np.array(v)  # a private, read-only copy: the caller's arrays stay writable
                v.flags.writeable = False
                object.__setattr__(self, f, v)

    def __len__(self) -> int:
        return self.offsets_m.shape[0]

    @classmethod
    def from_points(cls, offsets_m: npt.ArrayLike, amplitudes: npt.ArrayLike | None = None,
                    normals: npt.ArrayLike | None = None) -> "Scatterers":
        """A point-cloud target: offsets (K, 3) float64 metres, amplitudes (K,) (default 1),
        optional normals (K, 3) (normalised here)."""
        raw = np.asarray(offsets_m)
        if raw.dtype.kind not in "fiu" or raw.dtype == np.float32:
            raise ClisarTypeError(f"offsets_m: expected float64 (or integer) coordinates, got dtype {raw.dtype}; geometry stays float64")
        off = raw.astype(np.float64)
        if off.ndim != 2 or off.shape[1] != 3 or off.shape[0] == 0:
            raise ClisarValueError(f"offsets_m: expected shape (K, 3) with K >= 1, got {off.shape}")
        amp = np.ones(off.shape[0]) if amplitudes is None else np.array(amplitudes)
        if amp.dtype.kind in "iub":
            amp = amp.astype(np.float64)
        nrm = None
        if normals is not None:
            nrm = np.array(normals, dtype=np.float64)
            if nrm.shape != off.shape:
                raise ClisarValueError(f"normals: expected shape {off.shape}, got {nrm.shape}")
            ln = np.linalg.norm(nrm, axis=1)
            if not np.all(ln > 0):
                raise ClisarValueError(f"normals: row {int(np.flatnonzero(~(ln > 0))[0])} is the zero vector; expected non-zero normals")
            nrm = nrm / ln[:, None]
        return cls(offsets_m=off, amplitudes=amp, normals=nrm, normal_kind=None if nrm is None else "face")


def extract_scatterers(target: Target, mode: str = "edges", *, amplitude: str = "uniform", spacing_m: float | None = None,
                       range_resolution_m: float | None = None, density_per_m2: float | None = None,
                       feature_angle_deg: float = 30.0, silhouette_dirs: npt.ArrayLike | None = None,
                       specular_exponent: float = 2.0,
                       seed: int = 0, memory_limit_bytes: int | None = None) -> Scatterers:
    """Point scatterers of a target.

    Parameters
    ----------
    target : Target
    mode : "vertices" | "edges" | "surface" | "facets"
        ``"vertices"``: mesh vertices (or the points of a point cloud). ``"edges"``: sharp edges
        (dihedral angle > ``feature_angle_deg``), open boundaries, non-manifold edges and, for
        ``silhouette_dirs``, the silhouette contours seen from those directions, sampled at
        segment midpoints no further apart than ``spacing_m``. ``"surface"``: area-uniform
        random samples (trimesh, ``seed``) at ``density_per_m2``. ``"facets"``: triangle
        centres.
    amplitude : "uniform" | "area" | "specular"
        ``"uniform"``: all 1. ``"area"``: proportional to ``area_m2``, scaled to mean 1.
        ``"specular"``: the ``"area"`` amplitudes as the base of a per-pulse lobe
        ``a_k·max(0, −n̂_k·l̂)^specular_exponent`` (l̂: unit vector radar → scatterer), which the
        echo engine evaluates per pulse; :func:`specular_amplitudes` is its NumPy form.
    spacing_m, range_resolution_m : float or None
        Contour sample spacing, or the range resolution it is half of; give at most one. Default
        ``DEFAULT_RANGE_RESOLUTION_M / 2`` = 0.075 m: pass the radar's ``c/(2B)``.
    density_per_m2 : float or None
        Surface samples per m² (``mode="surface"`` only); default ``1/spacing_m²``.
    feature_angle_deg : float in [0, 180)
        Dihedral angle (between face normals) above which an edge is sharp.
    silhouette_dirs : (A, 3) float64 or None
        Body-frame directions towards the radar (see :func:`radar_directions_body`); edges between
        a face turned towards and a face turned away from any of them are added.
    specular_exponent : float > 0
        Lobe exponent n (``amplitude="specular"`` only). Larger is narrower: half power at
        ``arccos(0.5^(1/n))`` (n = 2: 45°; n = 20: 15°).
    seed : int
        Seeds ``"surface"`` sampling; all modes are deterministic.
    memory_limit_bytes : int or None
        Host memory the scatterers may take (default: half the physical memory). Exceeding it
        raises an error with the estimate before anything is allocated.

    Returns
    -------
    Scatterers
    """
    if not isinstance(target, Target):
        raise ClisarTypeError(f"target: expected a clisar Target (Target.from_file, Target.from_mesh, Target.builtin), got {type(target).__name__}")
    mode = _choice("mode", mode, MODES)
    amplitude = _choice("amplitude", amplitude, AMPLITUDE_MODELS)
    if spacing_m is not None and range_resolution_m is not None:
        raise ClisarValueError(f"spacing_m, range_resolution_m: give one of them, got spacing_m={spacing_m!r} and range_resolution_m={range_resolution_m!r}")
    if spacing_m is None:
        rr = DEFAULT_RANGE_RESOLUTION_M if range_resolution_m is None else _positive_float("range_resolution_m", range_resolution_m)
        spacing = 0.5 * rr
    else:
        spacing = _positive_float("spacing_m", spacing_m)
    if density_per_m2 is not None and mode != "surface":
        raise ClisarValueError(f"density_per_m2: applies to mode='surface' only, got mode={mode!r}")
    density = 1.0 / spacing**2 if density_per_m2 is None else _positive_float("density_per_m2", density_per_m2)
    fa = float(feature_angle_deg)
    if not (0.0 <= fa < 180.0):
        raise ClisarValueError(f"feature_angle_deg: expected an angle in [0, 180) degrees, got {feature_angle_deg!r}")
    exponent = None
    if amplitude == "specular":
        exponent = _positive_float("specular_exponent", specular_exponent)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ClisarTypeError(f"seed: expected an integer, got {seed!r}")
    limit = _memory_limit(memory_limit_bytes)
    dirs = None
    if silhouette_dirs is not None:
        if mode != "edges":
            raise ClisarValueError(f"silhouette_dirs: applies to mode='edges' only, got mode={mode!r}")
        dirs = _unit_rows("silhouette_dirs", silhouette_dirs)

    mesh = target.mesh
    if mesh is None:
        if mode != "vertices":
            raise ClisarValueError(f"mode: {target.name!r} is a point cloud (no faces), so mode={mode!r} does not apply; expected mode='vertices'")
        if amplitude != "uniform":
            raise ClisarValueError(f"amplitude: {target.name!r} is a point cloud without areas or normals; expected amplitude='uniform', got {amplitude!r}")
        offsets, normals, area, face = np.array(target.points_m), None, None, None
        part = np.array(target.face_part)
    else:
        if mode == "vertices":
            k_est = len(mesh.vertices)
        elif mode == "facets":
            k_est = len(mesh.faces)
        elif mode == "surface":
            k_est = _surface_count(mesh.area, density)
        else:
            k_est = None  # counted after edge selection, before sampling
        if k_est is not None:
            _check_memory(k_est, limit, mode, spacing, density, mesh.area)
        extract = {"vertices": _vertices, "facets": _facets, "surface": _surface, "edges": _edges}[mode]
        offsets, normals, area, face = extract(mesh, spacing=spacing, density=density, feature_angle_deg=fa, dirs=dirs,
                                               seed=int(seed), limit=limit)
        part = np.asarray(target.face_part)[face]
    k = offsets.shape[0]
    if k == 0:
        hint = " (no edge is sharper than feature_angle_deg; lower it or pass silhouette_dirs)" if mode == "edges" else ""
        raise ClisarValueError(f"mode: {mode!r} gave no scatterers for {target.name!r}{hint}")
    if amplitude == "uniform":
        amps = np.ones(k)
    else:
        mean = area.mean()
        amps = area / mean if mean > 0 else np.ones(k)
    kind = None if normals is None else {"vertices": "vertex", "edges": "edge"}.get(mode, "face")
    return Scatterers(offsets_m=np.ascontiguousarray(offsets, np.float64), amplitudes=amps, normals=normals, area_m2=area,
                      normal_kind=kind,
                      face_index=face, part_index=part, mode=mode, amplitude_model=amplitude, specular_exponent=exponent,
                      spacing_m=spacing if mode in ("edges", "surface") else None,
                      density_per_m2=density if mode == "surface" else None,
                      seed=int(seed) if mode == "surface" else None, part_names=target.part_names)


def _surface_count(area_m2: float, density: float) -> int:
    k = area_m2 * density
    return int(max(1, round(k))) if math.isfinite(k) else 2**63


def _check_memory(k: int, limit: int, mode: str, spacing: float, density: float, area: float) -> None:
    need = k * _BYTES_PER_SCATTERER
    if need <= limit:
        return
    if mode == "surface":
        how = f"mode='surface' at density_per_m2={density:g} over {area:.4g} m²"
        fix = "lower density_per_m2 (or raise spacing_m / range_resolution_m)"
    elif mode == "edges":
        how = f"mode='edges' at spacing_m={spacing:g}"
        fix = "raise spacing_m (or range_resolution_m), or raise feature_angle_deg"
    else:
        how = f"mode={mode!r} on this mesh"
        fix = "simplify the mesh or use mode='edges'/'surface' at a coarser spacing"
    raise ClisarValueError(
        f"{how} gives ~{k:.4g} scatterers needing ~{need / _GIB:.3g} GiB (about {_BYTES_PER_SCATTERER} B each), more than "
        f"memory_limit_bytes={limit} ({limit / _GIB:.3g} GiB); {fix}, or raise memory_limit_bytes")


def _vertices(mesh, **_):
    nv = len(mesh.vertices)
    fa = mesh.area_faces
    area = np.bincount(mesh.faces.ravel(), weights=np.repeat(fa / 3.0, 3), minlength=nv)
    face = np.full(nv, len(mesh.faces), np.int64)
    np.minimum.at(face, mesh.faces.ravel(), np.repeat(np.arange(len(mesh.faces), dtype=np.int64), 3))  # first face using it
    normals = np.array(mesh.vertex_normals, np.float64)
    ln = np.linalg.norm(normals, axis=1)
    bad = ~(ln > 0.5)  # normals that cancel (a fold): fall back to one adjacent face's normal
    normals[bad] = mesh.face_normals[face[bad]]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.array(mesh.vertices, np.float64), normals, area, face


def _facets(mesh, **_):
    return (np.array(mesh.triangles_center, np.float64), np.array(mesh.face_normals, np.float64),
            np.array(mesh.area_faces, np.float64), np.arange(len(mesh.faces), dtype=np.int64))


def _surface(mesh, *, density, seed, **_):
    k = _surface_count(mesh.area, density)
    points, face = trimesh.sample.sample_surface(mesh, k, seed=seed)
    face = np.asarray(face, np.int64)
    return (np.asarray(points, np.float64), np.array(mesh.face_normals[face], np.float64),
            np.full(k, mesh.area / k), face)


def _edges(mesh, *, spacing, feature_angle_deg, dirs, limit, **_):
    """Sample the selected unique edges at segment midpoints, ≤ spacing apart."""
    inv = mesh.edges_unique_inverse  # (3F,) occurrence → unique edge
    occ_face = mesh.edges_face  # (3F,) occurrence → face
    n_edges = len(mesh.edges_unique)
    count = np.bincount(inv, minlength=n_edges)
    order = np.argsort(inv, kind="stable")
    first = np.searchsorted(inv[order], np.arange(n_edges))
    f1 = occ_face[order[first]]
    f2 = np.where(count >= 2, occ_face[order[np.minimum(first + 1, len(order) - 1)]], f1)
    fn = mesh.face_normals
    n1, n2 = fn[f1], fn[f2]
    two = count == 2
    cos_angle = np.einsum("ij,ij->i", n1, n2)
    select = (count != 2) | (two & (cos_angle < math.cos(math.radians(feature_angle_deg))))
    if dirs is not None:
        s1, s2 = n1 @ dirs.T, n2 @ dirs.T  # (E, A)
        select |= two & np.any(s1 * s2 < 0, axis=1)
    idx = np.flatnonzero(select)
    v = mesh.vertices[mesh.edges_unique[idx]]  # (E, 2, 3)
    length = np.linalg.norm(v[:, 1] - v[:, 0], axis=1)
    nseg = np.maximum(1, np.ceil(length / spacing - 1e-9)).astype(np.int64)
    total = int(nseg.sum())
    _check_memory(total, limit, "edges", spacing, 0.0, 0.0)
    edge_of = np.repeat(np.arange(idx.size), nseg)
    start = np.cumsum(nseg) - nseg
    t = (np.arange(total) - start[edge_of] + 0.5) / nseg[edge_of]
    points = v[edge_of, 0] + t[:, None] * (v[edge_of, 1] - v[edge_of, 0])
    bis = n1[idx] + n2[idx]
    ln = np.linalg.norm(bis, axis=1)
    bis = np.where((ln > 1e-6)[:, None], bis / np.where(ln > 1e-6, ln, 1.0)[:, None], n1[idx])  # a 180° fold: one face
    normals = bis[edge_of]
    area = (length / nseg)[edge_of] * spacing
    return points, np.ascontiguousarray(normals), area, f1[idx][edge_of].astype(np.int64)


# ---------------------------------------------------------------------------------------------
# per-pulse geometry: directions, back faces, the specular lobe
# ---------------------------------------------------------------------------------------------
def _poses(los_m, rotations):
    los = np.asarray(los_m)
    if los.dtype != np.float64 or los.ndim != 2 or los.shape[1] != 3 or los.shape[0] == 0 or not np.all(np.isfinite(los)):
        raise ClisarValueError(f"los_m: expected a finite float64 array of shape (N, 3), got shape {los.shape} dtype {los.dtype}")
    norm = np.linalg.norm(los, axis=1)
    if not np.all(norm > 0):
        raise ClisarValueError(f"los_m: row {int(np.flatnonzero(~(norm > 0))[0])} is the zero vector; expected the radar-to-target vector of every pulse")
    rot = np.asarray(rotations)
    if rot.dtype != np.float64 or rot.shape != (los.shape[0], 3, 3) or not np.all(np.isfinite(rot)):
        raise ClisarValueError(f"rotations: expected a finite float64 array of shape ({los.shape[0]}, 3, 3), got shape {rot.shape} dtype {rot.dtype}")
    return los, rot


def radar_directions_body(los_m: npt.ArrayLike, rotations: npt.ArrayLike) -> np.ndarray:
    """(N, 3) unit vectors from the body origin towards the radar, body frame: −Rᵀ·los/|los|."""
    los, rot = _poses(los_m, rotations)
    u = -np.einsum("nji,nj->ni", rot, los)
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _radar_body(los, rot):
    """(N, 3) radar position relative to the body origin, body frame, metres."""
    return -np.einsum("nji,nj->ni", rot, los)


def _pulse_chunk(k: int) -> int:
    return max(1, (1 << 22) // max(1, k))  # ~32 MB of float64 per (pulses × K) temporary


def backface_visible(offsets_m: npt.ArrayLike, normals: npt.ArrayLike, los_m: npt.ArrayLike,
                     rotations: npt.ArrayLike) -> np.ndarray:
    """(N, K) bool: normal k faces the radar at pulse n, ``n̂_k · (o_k − p_n) < 0`` with p_n the
    radar in the body frame — the same test the echo engine's ``normals=`` applies."""
    los, rot = _poses(los_m, rotations)
    off = np.asarray(offsets_m, np.float64)
    nrm = _unit_rows("normals", normals)
    if nrm.shape != off.shape:
        raise ClisarValueError(f"normals: expected shape {off.shape} like offsets_m, got {nrm.shape}")
    p = _radar_body(los, rot)
    base = np.einsum("ki,ki->k", nrm, off)
    out = np.empty((los.shape[0], off.shape[0]), bool)
    step = _pulse_chunk(off.shape[0])
    for a in range(0, los.shape[0], step):
        out[a:a + step] = base[None, :] - p[a:a + step] @ nrm.T < 0
    return out


def specular_amplitudes(amplitudes: npt.ArrayLike, normals: npt.ArrayLike, specular_exponent: float,
                        offsets_m: npt.ArrayLike, los_m: npt.ArrayLike, rotations: npt.ArrayLike) -> np.ndarray:
    """(N, K) per-pulse amplitudes of the specular lobe, the NumPy form of what the echo engine
    evaluates on the device: ``a_k · max(0, −(R_n n̂_k)·l̂_nk)^n`` with
    ``l̂_nk = (los_n + R_n o_k)/|los_n + R_n o_k|`` (radar → scatterer). Real or complex ``a``."""
    los, rot = _poses(los_m, rotations)
    off = np.asarray(offsets_m, np.float64)
    nrm = _unit_rows("normals", normals)
    amp = np.asarray(amplitudes)
    if nrm.shape != off.shape or amp.shape != (off.shape[0],):
        raise ClisarValueError(f"normals, amplitudes: expected shapes {off.shape} and ({off.shape[0]},), got {nrm.shape} and {amp.shape}")
    n_exp = _positive_float("specular_exponent", specular_exponent)
    out = np.empty((los.shape[0], off.shape[0]), np.result_type(amp.dtype, np.float64))
    step = _pulse_chunk(off.shape[0])
    for a in range(0, los.shape[0], step):
        r, l_ = rot[a:a + step], los[a:a + step]
        world = l_[:, None, :] + np.einsum("nij,kj->nki", r, off)  # radar → scatterer
        world /= np.linalg.norm(world, axis=2, keepdims=True)
        nw = np.einsum("nij,kj->nki", r, nrm)
        c = np.maximum(0.0, -np.einsum("nki,nki->nk", nw, world))
        out[a:a + step] = amp[None, :] * c**n_exp
    return out


# ---------------------------------------------------------------------------------------------
# occlusion by ray casting
# ---------------------------------------------------------------------------------------------
def available_ray_backends() -> tuple[str, ...]:
    """Ray backends usable here: "embree" (needs embreex), "triangle" (needs rtree)."""
    out = []
    if _has_embree():
        out.append("embree")
    if importlib.util.find_spec("rtree") is not None:  # trimesh's numpy caster indexes triangles with it
        out.append("triangle")
    return tuple(out)


def _has_embree() -> bool:
    try:
        from trimesh.ray import has_embree
    except ImportError:
        return False
    return bool(has_embree)


def _intersector(target: Target, backend: str):
    backend = _choice("backend", backend, RAY_BACKENDS)
    have = available_ray_backends()
    if backend == "auto":
        if not have:
            raise ClisarError("backend: occlusion needs a ray backend: install rtree (trimesh's numpy ray caster) "
                              "or embreex (Embree, faster)")
        backend = have[0]
    elif backend not in have:
        pkg = "embreex" if backend == "embree" else "rtree"
        raise ClisarError(f"backend: {backend!r} needs the {pkg} package, which is not installed (pip install {pkg}); "
                          f"available: {', '.join(have) or 'none'}")
    key = ("ray", backend)
    if key not in target._cache:
        if backend == "embree":
            from trimesh.ray.ray_pyembree import RayMeshIntersector
        else:
            from trimesh.ray.ray_triangle import RayMeshIntersector
        target._cache[key] = RayMeshIntersector(target.mesh)
    return target._cache[key], backend


def aspect_groups(los_m: npt.ArrayLike, rotations: npt.ArrayLike,
                  aspect_step_deg: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Aspects at which occlusion is evaluated, and the aspect each pulse uses.

    Walks the pulses in order and opens a new aspect whenever the direction to the radar (body
    frame) has turned more than ``aspect_step_deg`` from the last one; each pulse then takes the
    aspect nearest to it (so every pulse is within ``aspect_step_deg``). 0 makes every pulse an
    aspect.

    Returns
    -------
    anchors : (A,) int64 — pulse index of each aspect; assign : (N,) int64 — aspect of each pulse.
    """
    u = radar_directions_body(los_m, rotations)
    step = float(aspect_step_deg)
    if not (math.isfinite(step) and 0.0 <= step <= 180.0):
        raise ClisarValueError(f"aspect_step_deg: expected an angle in [0, 180] degrees, got {aspect_step_deg!r}")
    n = u.shape[0]
    if step == 0.0:
        return np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64)
    cos_step = math.cos(math.radians(step))
    anchors = [0]
    while True:
        a = anchors[-1]
        far = np.flatnonzero(u[a + 1:] @ u[a] < cos_step)
        if far.size == 0:
            break
        anchors.append(a + 1 + int(far[0]))
    anchors = np.asarray(anchors, np.int64)
    assign = np.empty(n, np.int64)
    ua = u[anchors]
    step_n = max(1, (1 << 22) // anchors.size)
    for s in range(0, n, step_n):
        assign[s:s + step_n] = np.argmax(u[s:s + step_n] @ ua.T, axis=1)
    return anchors, assign


def occlusion_visible(target: Target, scatterers: Scatterers, los_m: npt.ArrayLike, rotations: npt.ArrayLike, *,
                      aspect_step_deg: float = 0.5, backend: str = "auto",
                      memory_limit_bytes: int | None = None) -> np.ndarray:
    """(N, K) bool: scatterer k is seen at pulse n — a face normal (``normal_kind="face"``)
    turns towards the radar at that pulse, and the ray from the scatterer (lifted off its surface
    along its normal) to the radar misses the target's mesh at the pulse's aspect
    (:func:`aspect_groups`). Vertex and edge scatterers are decided by the ray alone: it enters
    the body exactly when every adjacent face turns away. The scatterers need not come from this
    mesh (a point behind a plate).

    Accuracy, cost and backends: see the module docstring.
    """
    if not isinstance(target, Target) or target.mesh is None:
        raise ClisarValueError("target: occlusion casts rays against a mesh; expected a Target with faces "
                               f"(got {'a point cloud' if isinstance(target, Target) else type(target).__name__})")
    if not isinstance(scatterers, Scatterers):
        raise ClisarTypeError(f"scatterers: expected clisar Scatterers, got {type(scatterers).__name__}")
    los, rot = _poses(los_m, rotations)
    n, k = los.shape[0], len(scatterers)
    _check_pulse_memory(n, k, 1, _memory_limit(memory_limit_bytes))
    intersector, _ = _intersector(target, backend)
    anchors, assign = aspect_groups(los, rot, aspect_step_deg)
    off = scatterers.offsets_m
    nrm = scatterers.normals
    per_pulse_faces = nrm is not None and scatterers.normal_kind == "face"
    visible = backface_visible(off, nrm, los, rot) if per_pulse_faces else np.ones((n, k), bool)
    radar = _radar_body(los, rot)
    eps = max(1e-5 * float(np.linalg.norm(target.mesh.extents)), 1e-5)
    lift = off if nrm is None else off + eps * nrm  # off its own face, to the outside
    order = np.argsort(assign, kind="stable")
    bounds = np.searchsorted(assign[order], np.arange(anchors.size + 1))
    for a in range(anchors.size):
        pulses = order[bounds[a]:bounds[a + 1]]
        if pulses.size == 0:
            continue
        cast = np.flatnonzero(visible[pulses].any(axis=0))
        if cast.size == 0:
            continue
        d = radar[anchors[a]][None, :] - off[cast]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        origins = lift[cast] + eps * d
        hit = np.zeros(cast.size, bool)
        for s in range(0, cast.size, _RAY_CHUNK):
            hit[s:s + _RAY_CHUNK] = intersector.intersects_any(origins[s:s + _RAY_CHUNK], d[s:s + _RAY_CHUNK])
        if hit.any():
            visible[np.ix_(pulses, cast[hit])] = False
    return visible


# ---------------------------------------------------------------------------------------------
# what the echo engine gets
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class EchoInputs:
    """Arrays for ``clisar.echo_from_poses`` with a visibility model applied.

    ``amplitudes`` is (K,) unless occlusion made it per pulse (N, K). ``normals`` is set when
    the engine must cull back faces or evaluate the specular lobe; ``specular_exponent`` when it
    must evaluate the lobe. ``visibility`` is the model actually applied (``"none"`` when the
    scatterers carry no normals, or the target has no faces to occlude with); ``n_aspects``
    counts the ray-cast aspects (0 without occlusion).
    """

    offsets_m: np.ndarray
    amplitudes: np.ndarray
    normals: np.ndarray | None
    specular_exponent: float | None
    visibility: str
    n_aspects: int = 0

    def kwargs(self) -> dict:
        """Keyword arguments for ``echo_from_poses(..., freqs_hz, los_m, rotations, **kwargs)``."""
        out = {"offsets_m": self.offsets_m, "amplitudes": self.amplitudes, "normals": self.normals}
        if self.specular_exponent is not None:
            out["specular_exponent"] = self.specular_exponent
        return out

    def effective_amplitudes(self, los_m: npt.ArrayLike, rotations: npt.ArrayLike) -> np.ndarray:
        """(N, K): the amplitude each scatterer has at each pulse once the engine has culled
        back faces and applied the lobe — the NumPy reference of what the device sums."""
        los, rot = _poses(los_m, rotations)
        n, k = los.shape[0], self.offsets_m.shape[0]
        a = self.amplitudes
        if self.specular_exponent is not None:
            if a.ndim == 1:
                return specular_amplitudes(a, self.normals, self.specular_exponent, self.offsets_m, los, rot)
            if a.shape[0] != n:
                raise ClisarValueError(f"los_m: expected the {a.shape[0]} pulses the amplitudes were made for, got {n}")
            lobe = specular_amplitudes(np.ones(k), self.normals, self.specular_exponent, self.offsets_m, los, rot)
            return a * lobe
        full = np.broadcast_to(a, (n, k)) if a.ndim == 1 else a
        if full.shape[0] != n:
            raise ClisarValueError(f"los_m: expected the {full.shape[0]} pulses the amplitudes were made for, got {n}")
        if self.normals is None:
            return np.array(full)
        return np.where(backface_visible(self.offsets_m, self.normals, los, rot), full, 0)


def echo_inputs(scatterers: Scatterers, los_m: npt.ArrayLike, rotations: npt.ArrayLike, *, visibility: str = "backface",
                target: Target | None = None, aspect_step_deg: float = 0.5, backend: str = "auto",
                memory_limit_bytes: int | None = None) -> EchoInputs:
    """Apply a visibility model and give the echo engine its inputs.

    Parameters
    ----------
    scatterers : Scatterers
    los_m : (N, 3) float64, rotations : (N, 3, 3) float64
        The poses the echo will be computed for (as ``echo_from_poses`` takes them).
    visibility : "none" | "backface" | "occlusion"
        ``"backface"``: the normals go to the device. ``"occlusion"``: (N, K) amplitudes zeroed
        where a scatterer faces away or the mesh of ``target`` shadows it (see
        :func:`occlusion_visible`); the normals go to the device only for the specular lobe.
        Scatterers without normals fall back to ``"none"``
        for back faces; a point-cloud target to no occlusion. The specular lobe culls back faces
        by itself (``max(0, ·)``), whatever ``visibility`` says.
    target : Target or None
        The mesh to cast rays against (``"occlusion"`` only).
    aspect_step_deg, backend, memory_limit_bytes
        As in :func:`occlusion_visible`; the memory limit also bounds the (N, K) amplitudes.
    """
    if not isinstance(scatterers, Scatterers):
        raise ClisarTypeError(f"scatterers: expected clisar Scatterers, got {type(scatterers).__name__}")
    vis = _choice("visibility", visibility, VISIBILITIES)
    los, rot = _poses(los_m, rotations)
    s = scatterers
    applied = vis
    if vis == "occlusion":
        if target is None:
            raise ClisarValueError("target: visibility='occlusion' casts rays against the target's mesh; pass target=")
        if target.mesh is None:
            applied = "backface" if s.normals is not None else "none"
    if applied == "backface" and s.normals is None:
        applied = "none"
    # occlusion's (N, K) mask already holds the exact per-pulse back-face test: the device only
    # needs the normals for the specular lobe
    normals = s.normals if (applied == "backface" or s.specular_exponent is not None) else None
    if applied != "occlusion":
        return EchoInputs(offsets_m=s.offsets_m, amplitudes=s.amplitudes, normals=normals,
                          specular_exponent=s.specular_exponent, visibility=applied)
    limit = _memory_limit(memory_limit_bytes)
    _check_pulse_memory(los.shape[0], len(s), 1 + s.amplitudes.itemsize, limit)
    mask = occlusion_visible(target, s, los, rot, aspect_step_deg=aspect_step_deg, backend=backend, memory_limit_bytes=limit)
    amps = np.where(mask, s.amplitudes[None, :], 0).astype(s.amplitudes.dtype, copy=False)
    n_aspects = aspect_groups(los, rot, aspect_step_deg)[0].size
    return EchoInputs(offsets_m=s.offsets_m, amplitudes=amps, normals=normals, specular_exponent=s.specular_exponent,
                      visibility="occlusion", n_aspects=int(n_aspects))


# ---------------------------------------------------------------------------------------------
# small checks
# ---------------------------------------------------------------------------------------------
def _choice(name, value, options):
    if not isinstance(value, str) or value not in options:
        raise ClisarValueError(f"{name}: expected one of {', '.join(repr(o) for o in options)}, got {value!r}")
    return value


def _positive_float(name, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ClisarTypeError(f"{name}: expected a positive number, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise ClisarValueError(f"{name}: expected a finite number > 0, got {value!r}")
    return v


def _unit_rows(name, value) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype != np.float64 or a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0 or not np.all(np.isfinite(a)):
        raise ClisarValueError(f"{name}: expected a finite float64 array of shape (K, 3), got shape {a.shape} dtype {a.dtype}")
    ln = np.linalg.norm(a, axis=1)
    if not np.all(ln > 0):
        raise ClisarValueError(f"{name}: row {int(np.flatnonzero(~(ln > 0))[0])} is the zero vector; expected non-zero directions")
    return a / ln[:, None]


def _memory_limit(memory_limit_bytes) -> int:
    if memory_limit_bytes is None:
        try:
            return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2)
        except (AttributeError, ValueError, OSError):
            return 4 << 30
    if isinstance(memory_limit_bytes, bool) or not isinstance(memory_limit_bytes, (int, np.integer)) or memory_limit_bytes <= 0:
        raise ClisarValueError(f"memory_limit_bytes: expected a positive integer number of bytes, got {memory_limit_bytes!r}")
    return int(memory_limit_bytes)


def _check_pulse_memory(n: int, k: int, bytes_per: int, limit: int) -> None:
    need = n * k * bytes_per
    if need > limit:
        raise ClisarValueError(
            f"visibility: per-pulse occlusion for N={n} pulses × K={k} scatterers needs ~{need / _GIB:.3g} GiB "
            f"({bytes_per} B per pulse and scatterer), more than memory_limit_bytes={limit} ({limit / _GIB:.3g} GiB); "
            f"reduce the scatterer density (larger spacing_m, lower density_per_m2), split the pulses, use "
            f"visibility='backface', or raise memory_limit_bytes")
