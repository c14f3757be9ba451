"""Scene files: TOML text in (:func:`read_toml`, :func:`load_scene`, with file names relative to
the scene file's folder: :func:`resolve_paths`) and out (:func:`scene_to_toml`, commented, and
:func:`toml_value` for one value), and :func:`portable_scene`, the self-contained scene a run's
output folder stores.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import SceneError
from .specs import Scene, scene_from_dict
from .validation import file_sha256

if TYPE_CHECKING:
    import os

__all__ = ["read_toml", "load_scene", "resolve_paths", "toml_value", "scene_to_toml", "portable_scene"]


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
    scene = scene_from_dict(resolve_paths(data, base))
    return scene


def resolve_paths(data: dict, base: Path) -> dict:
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
def toml_value(value) -> str:
    """One value as TOML text: a boolean, number, string (a multi-line one as a ''' block) or list."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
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
            text = f"{f.name} = {toml_value(value)}"
            if comments:
                note = f.metadata.get("doc", "")
                choices = f.metadata.get("choices")
                choices = choices() if callable(choices) else choices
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
        lines.append(f"{key} = {toml_value(getattr(scene, key))}")
    lines.append("")
    for section in ("site", "radar", "target", "interval", "aperture", "noise", "motion", "imaging", "output"):
        emit(getattr(scene, section), section)
    return "\n".join(lines).rstrip() + "\n"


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
        from ..orbit import Satellite

        sat = Satellite.from_tle_file(t.tle_file, select=t.tle_name or None)
        changes.update(tle=f"{sat.name}\n{sat.line1}\n{sat.line2}", tle_file="", tle_name="")
    if t.model != "builtin":
        path = Path(t.model).expanduser().resolve()
        if path.suffix.lower() == ".gltf":
            changes.update(model=str(path), model_sha256=file_sha256(path))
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
