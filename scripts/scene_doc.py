"""Regenerate docs/scene.md from the scene dataclasses: python scripts/scene_doc.py"""

import dataclasses
from pathlib import Path

from clisar.scene import DEFAULT_SCENE, PRESETS, Scene


def rows(obj):
    out = ["| key | default | meaning |", "|---|---|---|"]
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            continue
        doc = f.metadata.get("doc", "").replace("|", "\\|")
        choices = f.metadata.get("choices")
        choices = choices() if callable(choices) else choices
        if choices:
            either = "a number or one of " if f.type == "float | str" else "one of "
            doc += " — " + either + ", ".join(f"`{c}`" if c else '`""`' for c in choices)
        shown = ("the ISS TLE (3 lines)" if isinstance(value, str) and "\n" in value else
                 repr(list(value)) if isinstance(value, tuple) else repr(value))
        out.append(f"| `{f.name}` | `{shown}` | {doc} |")
    return out


def main():
    lines = ["# Scene file reference", "",
             "A scene is a TOML file; every key is optional and takes the default shown. `clisar scene init scene.toml`",
             "writes the default scene with comments; `clisar run scene.toml --out DIR` runs it; `DIR/scene.toml` of any run",
             "reproduces it. Unknown keys and bad values are refused with the key path, the value, what was expected and the",
             "closest valid key. TOML has no null: optional strings are `\"\"` and optional numbers `0`, as each line says.",
             "File paths (`target.model`, `target.tle_file`) may be relative to the scene file's folder. A run's",
             "`DIR/scene.toml` is self-contained: the TLE as text, the mesh copied beside it with its SHA-256",
             "(`target.model_sha256`), so a copy of `DIR` re-runs anywhere.",
             "",
             "In Python a `clisar.Scene` is immutable (lists are tuples): make a changed copy with",
             "`scene.replace(**{\"noise.snr_db\": 0})`, which validates the result like a file.", "",
             "## [scene]", ""]
    top = ["| key | default | meaning |", "|---|---|---|"]
    for key in ("name", "seed", "device"):
        f = next(f for f in dataclasses.fields(Scene) if f.name == key)
        top.append(f"| `{key}` | `{getattr(DEFAULT_SCENE, key)!r}` | {f.metadata['doc']} |")
    lines += top + [""]
    for section in ("site", "radar", "target", "interval", "aperture", "noise", "motion", "imaging", "output"):
        obj = getattr(DEFAULT_SCENE, section)
        lines += [f"## [{section}]", "", type(obj).__doc__.strip().splitlines()[0], ""] + rows(obj) + [""]
    lines += ["## Presets", "", "`clisar scene init --preset NAME` writes the default scene with another radar "
              "(`clisar.scene.preset_scene(NAME)` in Python):", "",
              "| preset | radar | keys changed |", "|---|---|---|"]
    for name, (what, changes) in PRESETS.items():
        keys = ", ".join(f"`{k} = {v!r}`" for k, v in changes.items()) or "none"
        lines.append(f"| `{name}` | {what} | {keys} |")
    lines += [""]
    lines += ["## [imaging.rd], [imaging.omp], [imaging.admm], [imaging.iadmm], [imaging.fista]", "",
              "Per-method overrides of the shared imaging settings.", ""] + rows(DEFAULT_SCENE.imaging.iadmm) + [""]
    Path(__file__).resolve().parents[1].joinpath("docs", "scene.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
