"""The Go1's meshes for pictures and viewers: example-robot-data's COLLADA files converted (no rclpy).

The URDF draws the Go1 with seven COLLADA meshes (``meshes/*.dae`` of the installed
example-robot-data: trunk, hip, thigh, thigh_mirror, calf, and the head's depthCamera and
ultraSound, on five and three fixed links), which neither MuJoCo nor a glTF viewer loads. :func:`go1_meshes` converts them once, with trimesh (pycollada reads
the .dae), into a cache folder, and returns ``{stem: path}``:

* ``"stl"``: binary STL, which MuJoCo loads (the video's render model,
  :mod:`mujoco_bridge.render`). Coordinates are the URDF link frame's (metres, +Z up),
  exactly the .dae's.
* ``"glb"``: binary glTF 2.0 (``model/gltf-binary``, e.g. for Foxglove's ModelPrimitive),
  one mesh with a PBR material of the mesh's colour. Written as the glTF specification
  wants, +Y up: the link frame's (x, y, z) is stored as (x, z, -y) (:data:`LINK_TO_GLTF`),
  which a viewer that follows the specification turns back into its +Z-up world.

**Simplified.** The meshes are CAD exports (the trunk alone has hundreds of thousands of
triangles): MuJoCo's software renderer was slow on them (README "The video of a run"), and
its STL reader refuses more than 200k faces. Each mesh is welded (duplicate vertices merged) and
decimated by quadric error (fast-simplification, through trimesh) to at most
:data:`MAX_FACES` faces (the trunk 40k, the legs' 8k; the head's sensors have fewer); the bounding box moves by less
than 2 mm. Both formats hold the same simplified mesh.

**The cache** is ``$XDG_CACHE_HOME/legged_density_planner/meshes/<format>/`` (default
``~/.cache/...``), or ``$LEGGED_NAV_MESH_CACHE/<format>/``. Its ``manifest.json`` records
the conversion (:data:`CONVERSION`, the face budget) and each source's size and
modification time, and each mesh's faces, colour and bounds: a call with everything up
to date reads only the manifest; a changed source, budget or conversion is converted
again. Files are written to a temporary name and renamed (a reader never sees half a
file), under a lock file (two processes convert once). ``make deps`` warms it
(``python -m legged_density_planner.common.meshes``).

**Colours.** The .dae's material colour where it has one (hip, thigh, calf: a blue-grey),
else the colour of the URDF material its visual names (the trunk: "silver").

A conversion that fails raises :class:`MeshError` naming the file.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import io
import json
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legged_density_planner.common import robot

MESH_STEMS: tuple[str, ...] = ("trunk", "hip", "thigh", "thigh_mirror", "calf", "depthCamera", "ultraSound")
FORMATS: tuple[str, ...] = ("stl", "glb")
MAX_FACES: dict[str, int] = {"trunk": 40_000, "hip": 8_000, "thigh": 8_000, "thigh_mirror": 8_000, "calf": 8_000,
                             "depthCamera": 8_000, "ultraSound": 8_000}      # the last two have fewer already
CONVERSION = 1              # raised when the conversion changes: a cache of another one is converted again
MANIFEST = "manifest.json"
CACHE_ENV = "LEGGED_NAV_MESH_CACHE"
# the glb's coordinates from the link frame's: +90 deg about x turns +Z up into glTF's +Y up
LINK_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
DEFAULT_RGBA = (0.6, 0.6, 0.6, 1.0)


class MeshError(RuntimeError):
    """A mesh of the Go1 could not be found or converted; the message names the file."""


@dataclass(frozen=True)
class MeshInfo:
    """One converted mesh: its file, faces, colour (RGBA in [0, 1]) and bounds (link frame, m)."""

    path: Path
    faces: int
    rgba: tuple[float, float, float, float]
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class Visual:
    """A mesh visual of the URDF: which link draws which mesh where (the visual's origin in the link)."""

    link: str
    stem: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    rgba: tuple[float, float, float, float] | None     # the URDF material's colour, if it names one


def cache_root() -> Path:
    """The folder above the per-format caches."""
    given = os.environ.get(CACHE_ENV)
    if given:
        return Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "legged_density_planner" / "meshes"


def cache_dir(fmt: str) -> Path:
    _check_format(fmt)
    return cache_root() / fmt


def source_path(stem: str) -> Path:
    """The .dae of ``stem`` in the installed example-robot-data."""
    if stem not in MESH_STEMS:
        raise MeshError(f"no Go1 mesh {stem!r} (known: {', '.join(MESH_STEMS)})")
    return robot.go1_description_dir() / "meshes" / f"{stem}.dae"


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"mesh format must be one of {FORMATS}, got {fmt!r}")


def _floats(text: str | None, n: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in (text or "").split())
    return values if len(values) == n else (0.0,) * n


@functools.lru_cache(maxsize=1)
def urdf_visuals() -> tuple[Visual, ...]:
    """The URDF's mesh visuals, in the file's order (non-mesh visuals are left out)."""
    path = robot.go1_urdf_path()
    root = ET.parse(path).getroot()
    colours = {m.get("name"): tuple(float(v) for v in m.find("color").get("rgba").split())
               for m in root.findall("material") if m.find("color") is not None}
    out = []
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            if mesh is None:
                continue
            stem = Path(mesh.get("filename", "")).stem
            if stem not in MESH_STEMS:
                raise MeshError(f"{path}: link {link.get('name')} draws an unknown mesh {mesh.get('filename')!r}")
            if any(float(s) != 1.0 for s in (mesh.get("scale") or "1 1 1").split()):
                raise MeshError(f"{path}: link {link.get('name')} scales its mesh ({mesh.get('scale')}): not supported")
            origin = visual.find("origin")
            material = visual.find("material")
            rgba = None
            if material is not None:
                colour = material.find("color")
                rgba = tuple(float(v) for v in colour.get("rgba").split()) if colour is not None \
                    else colours.get(material.get("name"))
            out.append(Visual(link.get("name"), stem,
                              _floats(origin.get("xyz") if origin is not None else None, 3),
                              _floats(origin.get("rpy") if origin is not None else None, 3), rgba))
    return tuple(out)


def _urdf_rgba(stem: str):
    return next((v.rgba for v in urdf_visuals() if v.stem == stem and v.rgba is not None), None)


def _source_stamp(src: Path) -> dict:
    st = src.stat()
    return {"source": str(src), "source_size": st.st_size, "source_mtime_ns": st.st_mtime_ns}


@functools.lru_cache(maxsize=len(MESH_STEMS))
def _simplified(stem: str):
    """(welded and decimated trimesh.Trimesh, RGBA) of a .dae (cached: both formats use it)."""
    import trimesh   # heavy (and only needed when converting): not imported with this module

    src = source_path(stem)
    if not src.is_file():
        raise MeshError(f"{src}: the Go1 mesh {stem!r} is not installed (example-robot-data)")
    try:
        scene = trimesh.load(src, force="scene")
        rgba = None
        for geometry in scene.geometry.values():
            material = getattr(geometry.visual, "material", None)
            colour = getattr(material, "baseColorFactor", None)
            if colour is None:
                colour = getattr(material, "diffuse", None)
            if colour is not None:
                rgba = tuple(round(float(c) / 255.0, 4) for c in np.asarray(colour, float)[:4])
                break
        mesh = scene.to_geometry()
        mesh.merge_vertices()
        if len(mesh.faces) > MAX_FACES[stem]:
            mesh = mesh.simplify_quadric_decimation(face_count=MAX_FACES[stem])
    except MeshError:
        raise
    except Exception as exc:    # noqa: BLE001 - any reader or decimation failure, named with its file
        raise MeshError(f"{src}: could not be converted ({type(exc).__name__}: {exc})") from exc
    if len(mesh.faces) == 0:
        raise MeshError(f"{src}: no triangles after conversion")
    return mesh, rgba or _urdf_rgba(stem) or DEFAULT_RGBA


def _encode(mesh, rgba, fmt: str) -> bytes:
    import trimesh

    if fmt == "stl":
        return mesh.export(file_type="stl")
    gltf = mesh.copy()
    gltf.apply_transform(_homogeneous(LINK_TO_GLTF))
    gltf.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=[int(round(255 * c)) for c in rgba], metallicFactor=0.3, roughnessFactor=0.6))
    return gltf.export(file_type="glb")


def _homogeneous(rotation) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    return out


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)        # mkstemp's 0600 would keep the cache from other users of the machine
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def _locked(folder: Path):
    with open(folder / ".lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _read_manifest(folder: Path) -> dict:
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if manifest.get("conversion") != CONVERSION or manifest.get("max_faces") != MAX_FACES:
        return {}
    return manifest.get("meshes", {})


def _up_to_date(folder: Path, entry: dict | None, stem: str) -> bool:
    if not entry:
        return False
    try:
        fresh = _source_stamp(source_path(stem))
        size = (folder / entry["file"]).stat().st_size
    except OSError:
        return False
    return all(entry.get(k) == v for k, v in fresh.items()) and size == entry.get("size")


def convert(fmt: str, stems=MESH_STEMS, log=None) -> dict[str, MeshInfo]:
    """Convert what is missing or stale in the cache of ``fmt``; the manifest's meshes."""
    folder = cache_dir(fmt)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MeshError(f"{folder}: the mesh cache cannot be made: {exc}") from exc
    with _locked(folder):
        entries = _read_manifest(folder)
        changed = False
        for stem in stems:
            if _up_to_date(folder, entries.get(stem), stem):
                continue
            mesh, rgba = _simplified(stem)
            src = source_path(stem)
            try:
                data = _encode(mesh, rgba, fmt)
            except Exception as exc:    # noqa: BLE001 - named with its file
                raise MeshError(f"{src}: could not be written as {fmt} ({type(exc).__name__}: {exc})") from exc
            path = folder / f"{stem}.{fmt}"
            _write_atomic(path, data)
            entries[stem] = {**_source_stamp(src), "file": path.name, "size": len(data), "faces": int(len(mesh.faces)),
                             "vertices": int(len(mesh.vertices)), "rgba": list(rgba),
                             "bounds": np.asarray(mesh.bounds, float).round(6).tolist()}
            changed = True
            if log is not None:
                log(f"meshes: {src.name} -> {path} ({len(mesh.faces)} faces, {len(data) / 1e6:.2f} MB)")
        if changed:
            _write_atomic(folder / MANIFEST, json.dumps(
                {"conversion": CONVERSION, "max_faces": MAX_FACES, "meshes": entries}, indent=2).encode())
    return {stem: MeshInfo(folder / e["file"], e["faces"], tuple(e["rgba"]), tuple(map(tuple, e["bounds"])))
            for stem, e in entries.items() if stem in stems}


def go1_meshes(fmt: str = "stl") -> dict[str, Path]:
    """{stem: converted file} of the Go1's seven meshes in ``fmt`` ("stl" or "glb"), converted
    into the cache the first time (:func:`convert`); :class:`MeshError` naming the file if
    one cannot be converted."""
    return {stem: info.path for stem, info in mesh_infos(fmt).items()}


def mesh_infos(fmt: str = "stl") -> dict[str, MeshInfo]:
    """As :func:`go1_meshes`, with each mesh's faces, colour and bounds."""
    _check_format(fmt)
    return convert(fmt)


def load_glb(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (N, 3) in the link frame, faces (M, 3)) of a converted .glb (for checks)."""
    import trimesh

    mesh = trimesh.load(io.BytesIO(Path(path).read_bytes()), file_type="glb", force="scene").to_geometry()
    return np.asarray(mesh.vertices) @ LINK_TO_GLTF, np.asarray(mesh.faces)


def main(argv=None) -> int:
    """Convert every format (``make deps``): each conversion is printed, and where the meshes
    are (with ``--quiet``, only when something was converted); 1 if one fails."""
    quiet = "--quiet" in (sys.argv[1:] if argv is None else argv)
    try:
        for fmt in FORMATS:
            converted = []
            infos = convert(fmt, log=lambda text: (converted.append(text), print(text, flush=True)))
            if converted or not quiet:
                print(f"meshes: the Go1's {len(infos)} meshes as {fmt} in {cache_dir(fmt)}")
    except MeshError as exc:
        print(f"meshes: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
