"""The NAO's URDF, as shipped by qibullet, and a mesh-free copy of it that PyBullet can load.

qibullet ships ``qibullet/robot_data/nao.urdf`` but not the meshes it names (they come from a
separate, licensed download that cannot run here). pytorch-kinematics only needs the joints, so it
reads the URDF as it is. PyBullet refuses to load a link whose mesh is missing, so
:func:`primitive_urdf_path` writes a copy in which every ``<mesh>`` is replaced by a ``<box>``
sized from that link's inertia (the box of uniform density with the same principal moments),
placed at the link's centre of mass. Joints, inertials and every other element are copied
unchanged, so forward kinematics in PyBullet and in pytorch-kinematics agree exactly.

The copy is made at run time into a cache folder (``$GHDBN_TORCH_CACHE`` or
``~/.cache/ghdbn-torch``), is keyed by a hash of the source URDF, and is rebuilt whenever it is
missing. Nothing is downloaded and no mesh file is read.
"""

from __future__ import annotations

import hashlib
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from .._extras import MissingExtraError, missing_message
from .._files import atomic_write

__all__ = [
    "default_cache_dir",
    "mesh_free_urdf_text",
    "nao_urdf_path",
    "nao_urdf_text",
    "primitive_urdf_path",
]

#: Box sides (metres) are clipped to this range: large enough to be seen and to collide, small
#: enough that the few links with odd inertia data do not swallow the robot.
MIN_SIDE = 0.01
MAX_SIDE = 0.20


def nao_urdf_path() -> Path:
    """Path of ``nao.urdf`` inside the installed ``qibullet`` package.

    Raises:
        MissingExtraError: if qibullet is not installed (the ``[robot]`` extra).
        FileNotFoundError: if qibullet is installed without its robot data.
    """
    import importlib.util

    try:
        spec = importlib.util.find_spec("qibullet")
    except (ImportError, ValueError):  # a broken or blocked installation reads as none
        spec = None
    if spec is None or spec.origin is None:
        raise MissingExtraError(missing_message("qibullet", "the NAO's URDF (shipped by qibullet)"), name="qibullet")
    path = Path(spec.origin).parent / "robot_data" / "nao.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"qibullet is installed but {path} is missing")
    return path


def nao_urdf_text() -> str:
    """The NAO URDF as shipped by qibullet (meshes referenced but absent)."""
    return nao_urdf_path().read_text()


def default_cache_dir() -> Path:
    """``$GHDBN_TORCH_CACHE`` if set, else ``~/.cache/ghdbn-torch``."""
    env = os.environ.get("GHDBN_TORCH_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "ghdbn-torch"


def _box_from_inertial(inertial: ET.Element | None) -> tuple[tuple[float, float, float], str, str]:
    """Sides, origin xyz and origin rpy of the uniform box matching a link's inertia.

    For a box of mass m and sides (a, b, c), Ixx = m (b² + c²) / 12 and so on, hence
    a² = 6 (Iyy + Izz − Ixx) / m. The diagonal of the URDF's inertia is used (the NAO's
    products of inertia are small); sides are clipped to ``[MIN_SIDE, MAX_SIDE]``.
    """
    xyz, rpy = "0 0 0", "0 0 0"
    if inertial is None:
        return (MIN_SIDE,) * 3, xyz, rpy
    origin = inertial.find("origin")
    if origin is not None:
        xyz = origin.get("xyz", xyz)
        rpy = origin.get("rpy", rpy)
    mass_el, inertia = inertial.find("mass"), inertial.find("inertia")
    mass = float(mass_el.get("value", 0.0)) if mass_el is not None else 0.0
    if inertia is None or mass <= 1e-4:
        return (MIN_SIDE,) * 3, xyz, rpy
    ixx, iyy, izz = (float(inertia.get(k, 0.0)) for k in ("ixx", "iyy", "izz"))
    squares = (6 * (iyy + izz - ixx) / mass, 6 * (ixx + izz - iyy) / mass, 6 * (ixx + iyy - izz) / mass)
    sides = tuple(min(MAX_SIDE, max(MIN_SIDE, math.sqrt(max(s, 0.0)))) for s in squares)
    return sides, xyz, rpy  # type: ignore[return-value]


def mesh_free_urdf_text(urdf_text: str | None = None) -> str:
    """A copy of a URDF with every ``<mesh>`` geometry replaced by a primitive box.

    Each link's visual and collision meshes become one box sized and placed by
    :func:`_box_from_inertial`; the element's own ``<origin>`` is replaced by the box's.
    Everything else — joints, limits, inertials, materials, primitive geometry already there —
    is kept byte-for-byte in meaning.

    Args:
        urdf_text: URDF source; the qibullet NAO if ``None``.

    Returns:
        The new URDF as a string; it names no file.
    """
    root = ET.fromstring(nao_urdf_text() if urdf_text is None else urdf_text)
    if root.tag != "robot":
        raise ValueError(f"expected a URDF whose root element is <robot>, got <{root.tag}>")
    for link in root.iter("link"):
        sides, xyz, rpy = _box_from_inertial(link.find("inertial"))
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                geometry = element.find("geometry")
                if geometry is None or geometry.find("mesh") is None:
                    continue
                for child in list(geometry):
                    geometry.remove(child)
                ET.SubElement(geometry, "box", size=" ".join(f"{s:.5f}" for s in sides))
                origin = element.find("origin")
                if origin is None:
                    origin = ET.SubElement(element, "origin")
                origin.set("xyz", xyz)
                origin.set("rpy", rpy)
    text = ET.tostring(root, encoding="unicode")
    if "<mesh" in text:  # pragma: no cover - a mesh outside link/visual|collision/geometry
        raise ValueError("a <mesh> element remains outside any link geometry")
    return '<?xml version="1.0" ?>\n' + text + "\n"


def primitive_urdf_path(cache_dir: str | os.PathLike | None = None) -> Path:
    """Path of the mesh-free NAO URDF, written into ``cache_dir`` if it is not there yet.

    The file name carries a hash of the source URDF, so a new qibullet release gets a new copy.
    It is written atomically (temporary file, then rename), so concurrent callers are safe.

    Args:
        cache_dir: folder for the copy; :func:`default_cache_dir` if ``None``.

    Returns:
        Path of a URDF that PyBullet loads without any mesh file.
    """
    source = nao_urdf_text()
    digest = hashlib.sha256(source.encode()).hexdigest()[:12]
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = folder / f"nao_primitives_{digest}.urdf"
    if path.is_file():
        return path
    text = mesh_free_urdf_text(source)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
    return path
