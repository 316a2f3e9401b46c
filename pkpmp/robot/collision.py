"""A description's own collision geometry: the URDF ``<collision>`` elements, through Pinocchio's
``GeometryModel`` (coal shapes), for the limits' clearances (``docs/limits.md``).

Every ``<collision>`` whose geometry loads is used for its link: boxes, cylinders, spheres, capsules, and
meshes whose file is found. A mesh is looked up as URDF tools do: ``package://PKG/PATH`` as ``PATH`` or
``PKG/PATH`` under the description's folder and its parents, ``file://PATH`` and plain paths (relative to the
description's folder). A ``<collision>`` whose mesh is not found is left out and noted (third-party
descriptions are often shared without their meshes); the link then gets pkpmp's generated capsules, as a
description without collision geometry does.

Facts relied on (Pinocchio 4.1, read and measured): ``buildGeomFromUrdfString(model, xml, COLLISION,
package_dirs=...)`` attaches each ``<collision>`` to the joint that carries its link, with its placement in
that joint's frame, and raises ``ValueError("Mesh ... could not be found.")`` for a single missing mesh, so
missing meshes are removed from the text before it is parsed; a link without ``<collision>`` gets no object.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pinocchio as pin

__all__ = ["CollisionGeometry", "read_collision_geometry"]


@dataclass(frozen=True)
class CollisionGeometry:
    """The collision objects of a description that load (``model``: a Pinocchio ``GeometryModel``, one object
    per ``<collision>``, each on the joint that carries its link), the links they cover, and what was left out."""

    model: pin.GeometryModel
    links: tuple[str, ...]
    notes: tuple[str, ...]


def _folder(source: str) -> Path | None:
    """The folder of the description file (``None`` for bundled descriptions and text)."""
    if source.startswith(("bundled:", "example:")) or not source:
        return None
    p = Path(source)
    return p.parent if p.suffix else None


def _resolve(filename: str, folder: Path | None) -> Path | None:
    """The mesh file a URDF ``filename`` names, or ``None`` where it is not found (module docstring)."""
    if filename.startswith("file://"):
        candidates = [Path(filename[len("file://") :])]
    elif filename.startswith("package://"):
        rest = filename[len("package://") :].lstrip("/")
        package, _, inner = rest.partition("/")
        roots = [folder, *folder.parents] if folder is not None else []
        candidates = [root / rest for root in roots] + ([root / inner for root in roots] if inner else [])
        if not inner:
            candidates += [root / package for root in roots]
    else:
        p = Path(filename)
        candidates = [p] if p.is_absolute() else ([folder / p] if folder is not None else [])
    return next((c.resolve() for c in candidates if c.is_file()), None)


def read_collision_geometry(model: pin.Model, urdf_xml: str, source: str) -> CollisionGeometry:
    """The description's collision geometry (module docstring). ``model``: the robot's Pinocchio model (its
    links are the URDF's); ``source``: where the description came from (its folder resolves meshes)."""
    root = ET.fromstring(urdf_xml)
    folder = _folder(source)
    missing: list[tuple[str, str]] = []  # (link, filename)
    kept = 0
    for link in root.findall("link"):
        for col in list(link.findall("collision")):
            mesh = col.find("geometry/mesh")
            if mesh is None:
                kept += 1
                continue
            name = mesh.get("filename", "")
            found = _resolve(name, folder)
            if found is None:
                link.remove(col)
                missing.append((link.get("name", ""), name))
            else:
                mesh.set("filename", str(found))
                kept += 1
    notes: tuple[str, ...] = ()
    if missing:
        shown = ", ".join(f"{link} ({name})" for link, name in missing[:3]) + (", ..." if len(missing) > 3 else "")
        notes = (
            f"{len(missing)} collision mesh(es) not found"
            + (f" near {folder}" if folder is not None else "")
            + f": {shown}; generated capsules are used for those links",
        )
    if not kept:
        return CollisionGeometry(pin.GeometryModel(), (), notes)
    geom = pin.buildGeomFromUrdfString(model, ET.tostring(root, encoding="unicode"), pin.GeometryType.COLLISION)
    links = tuple(dict.fromkeys(model.frames[o.parentFrame].name for o in geom.geometryObjects))
    return CollisionGeometry(geom, links, notes)
