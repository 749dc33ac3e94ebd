"""Loading a robot description (URDF or MJCF) into a `mujoco.MjSpec`, robust to missing meshes.

MuJoCo's URDF import resolves meshes against `compiler.meshdir` (default `meshes`, which doubles
the prefix of files named `meshes/...`), discards visual geoms by default and fuses fixed links.
We rewrite the URDF in memory instead: every mesh path is made absolute (relative to the URDF's
folder, `package://` tried against its parent folders), meshes that are missing or in a format
MuJoCo cannot read are dropped with a `MissingMeshWarning`, and the compiler keeps visual geoms
and fixed links (so head/hand links stay addressable bodies).
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Literal

import mujoco

# Formats MuJoCo 3.x/4.x decodes without plugins.
MESH_FORMATS = (".stl", ".obj", ".msh")

Geoms = Literal["visual", "collision", "both"]


class MissingMeshWarning(UserWarning):
    """A mesh referenced by a description file was not found (or cannot be read) and was skipped."""


class DescriptionError(ValueError):
    """A robot description file cannot be loaded; the message names the file and the problem."""


def _resolve_mesh(filename: str, base: Path) -> Path | None:
    if filename.startswith("package://"):
        rel = filename[len("package://") :]
        # package://<pkg>/<path>: try the URDF folder and its parents, with and without <pkg>.
        parts = Path(rel).parts
        for root in (base, *base.parents[:3]):
            for cand in (root / Path(*parts), root / Path(*parts[1:])) if len(parts) > 1 else (root / rel,):
                if cand.is_file():
                    return cand.resolve()
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    p = Path(filename)
    p = p if p.is_absolute() else base / p
    return p.resolve() if p.is_file() else None


def prepare_urdf(path: str | Path, geoms: Geoms = "visual") -> str:
    """The URDF text at ``path`` made loadable by MuJoCo from anywhere (see the module docstring).

    ``geoms``: keep ``visual`` shapes (falling back to a link's collision shapes when it has no
    visual), ``collision`` shapes only, or ``both``.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise DescriptionError(f"{path}: cannot read the URDF ({e})") from e
    if root.tag != "robot":
        raise DescriptionError(f"{path}: root element is <{root.tag}>, expected <robot>")
    base = path.resolve().parent
    skipped: list[str] = []
    for link in root.findall("link"):
        visuals, collisions = link.findall("visual"), link.findall("collision")
        for kind, elems in (("visual", visuals), ("collision", collisions)):
            for el in elems:
                mesh = el.find("geometry/mesh")
                if mesh is None:
                    continue
                fn = mesh.get("filename", "")
                resolved = _resolve_mesh(fn, base)
                if resolved is None or resolved.suffix.lower() not in MESH_FORMATS:
                    why = "not found" if resolved is None else f"unsupported format {resolved.suffix}"
                    skipped.append(f"{link.get('name')}/{kind}: {fn} ({why})")
                    link.remove(el)
                    continue
                mesh.set("filename", str(resolved))
        visuals, collisions = link.findall("visual"), link.findall("collision")
        if geoms == "visual" and visuals:
            for el in collisions:
                link.remove(el)
        elif geoms == "visual":
            # MuJoCo imports <collision> only as group-0 geoms; turn them into visuals to show them.
            for el in collisions:
                el.tag = "visual"
        elif geoms == "collision":
            for el in visuals:
                link.remove(el)
    if skipped:
        warnings.warn(
            f"{path}: skipped {len(skipped)} geom(s) with missing meshes: "
            + "; ".join(skipped[:8])
            + (" ..." if len(skipped) > 8 else ""),
            MissingMeshWarning,
            stacklevel=3,
        )
    for m in root.findall("mujoco"):
        root.remove(m)
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", discardvisual="false", fusestatic="false", strippath="false")
    return ET.tostring(root, encoding="unicode")


def load_description(path: str | Path, geoms: Geoms = "visual") -> mujoco.MjSpec:
    """A `mujoco.MjSpec` for a URDF or MJCF file; missing meshes are skipped with a warning.

    The robot's root link becomes a body under the world with no joint (a fixed base).
    """
    path = Path(path)
    if not path.is_file():
        raise DescriptionError(f"{path}: robot description file not found")
    try:
        if path.suffix.lower() == ".urdf":
            spec = mujoco.MjSpec.from_string(prepare_urdf(path, geoms))
            spec.meshdir = str(path.resolve().parent)
        else:
            spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as e:
        raise DescriptionError(f"{path}: MuJoCo cannot load it ({e})") from e
    # links without <inertial> (common for visual-only links) would not compile as moving bodies
    spec.compiler.boundmass = max(spec.compiler.boundmass, 1e-4)
    spec.compiler.boundinertia = max(spec.compiler.boundinertia, 1e-7)
    if spec.worldbody.first_body() is None:
        raise DescriptionError(f"{path}: the description has no bodies")
    return spec
