"""The Go1's meshes converted from example-robot-data's COLLADA files (common.meshes): both
formats made once into a fresh cache, of the URDF's scale and orientation once MuJoCo places
them (against the URDF's collision boxes, on all four legs), the glb the same mesh, a broken
source named in the error, and the render model's fallback to primitives."""

from __future__ import annotations

import json
import os

import mujoco
import numpy as np
import pytest

from legged_density_planner.common import meshes, robot
from mujoco_bridge import model as mjmodel, render


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A fresh cache with both formats converted into it (the conversion under test)."""
    folder = tmp_path_factory.mktemp("mesh_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(meshes.CACHE_ENV, str(folder))
        meshes._simplified.cache_clear()
        made = {fmt: meshes.mesh_infos(fmt) for fmt in meshes.FORMATS}
        yield folder, made
    meshes._simplified.cache_clear()


def test_every_mesh_of_the_urdf_is_converted_to_both_formats(cache):
    folder, made = cache
    urdf_stems = {v.stem for v in meshes.urdf_visuals()}
    assert urdf_stems == set(meshes.MESH_STEMS)
    assert {"trunk", "hip", "thigh", "thigh_mirror", "calf"} <= urdf_stems
    for fmt, infos in made.items():
        assert set(infos) == set(meshes.MESH_STEMS)
        for stem, info in infos.items():
            assert info.path == folder / fmt / f"{stem}.{fmt}" and info.path.stat().st_size > 10_000, info
            assert 100 < info.faces <= meshes.MAX_FACES[stem]
            assert all(0.0 <= c <= 1.0 for c in info.rgba)
        assert oct(infos["trunk"].path.stat().st_mode & 0o777) == "0o644"
        manifest = json.loads((folder / fmt / meshes.MANIFEST).read_text())
        assert manifest["conversion"] == meshes.CONVERSION and set(manifest["meshes"]) == set(meshes.MESH_STEMS)
    assert (folder / "stl" / "trunk.stl").read_bytes()[80:84] == np.uint32(made["stl"]["trunk"].faces).tobytes()
    assert (folder / "glb" / "trunk.glb").read_bytes()[:4] == b"glTF"
    assert not [p for p in folder.rglob("*.tmp")], "a temporary file was left behind"


def test_a_second_call_converts_nothing(cache, monkeypatch):
    folder, made = cache
    monkeypatch.setenv(meshes.CACHE_ENV, str(folder))
    stamps = {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file() and p.name != ".lock"}

    def no_conversion(stem):
        raise AssertionError(f"{stem} converted again")

    monkeypatch.setattr(meshes, "_simplified", no_conversion)
    assert meshes.go1_meshes("stl") == {s: i.path for s, i in made["stl"].items()}
    assert meshes.go1_meshes("glb") == {s: i.path for s, i in made["glb"].items()}
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def test_a_changed_source_is_converted_again(cache, monkeypatch, tmp_path):
    """The manifest holds each source's size and time: a touched .dae is converted again (and
    only it), into a copy of the cache."""
    folder, _ = cache
    copy = tmp_path / "cache"
    for fmt in meshes.FORMATS:
        (copy / fmt).mkdir(parents=True)
        for p in (folder / fmt).iterdir():
            (copy / fmt / p.name).write_bytes(p.read_bytes())
    monkeypatch.setenv(meshes.CACHE_ENV, str(copy))
    manifest = copy / "stl" / meshes.MANIFEST
    entries = json.loads(manifest.read_text())
    entries["meshes"]["calf"]["source_mtime_ns"] -= 1
    manifest.write_text(json.dumps(entries))
    converted = []
    meshes.convert("stl", log=converted.append)
    assert len(converted) == 1 and "calf.dae" in converted[0]
    assert json.loads(manifest.read_text())["meshes"]["calf"] == \
        json.loads((folder / "stl" / meshes.MANIFEST).read_text())["meshes"]["calf"]


def _collision_boxes(model):
    """{link: [(geom id, half sizes)]} of the robot's collision boxes."""
    out = {}
    for g in range(model.ngeom):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g])
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX and model.geom_bodyid[g] != 0 \
                and model.geom_size[g].min() > 0.005:
            out.setdefault(body, []).append(g)
    return out


def _world_box(data, g, half):
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return corners @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]


def _world_mesh(model, data, g):
    mesh = model.geom_dataid[g]
    start, n = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    return model.mesh_vert[start:start + n] @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]


def test_meshes_sit_on_the_urdf_collision_geometry_in_mujoco(cache, monkeypatch):
    """In the render model at the nominal stand, each link's mesh (MuJoCo's vertices, placed by
    its geom) against that link's collision box (trunk 0.376 x 0.0935 x 0.114 m, thighs and
    calves 0.213 m long): the box's centre inside the mesh's box, each extent within a factor
    (0.75 .. 4: the thigh mesh holds its motor) of the collision box's (a mesh in mm, cm or inches is far outside), and the
    longest axis the same (a visual origin left out would turn a leg sideways)."""
    folder, _ = cache
    monkeypatch.setenv(meshes.CACHE_ENV, str(folder))
    model, robot_drawn, note = render.render_model(())
    assert robot_drawn == "meshes", note
    data = mujoco.MjData(model)
    idx = mjmodel.indices(model)
    height, joints = robot.nominal_stand()
    data.qpos[idx.root_qpos:idx.root_qpos + 7] = [0, 0, height, 1, 0, 0, 0]
    data.qpos[idx.qpos] = joints
    mujoco.mj_kinematics(model, data)
    visuals = {}
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            visuals.setdefault(model.geom_bodyid[g], []).append(g)
    boxes = _collision_boxes(model)
    checked = []
    for link, geoms in boxes.items():
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link)
        assert body in visuals, f"{link} has a collision box but no mesh"
        verts = np.vstack([_world_mesh(model, data, g) for g in visuals[body]])
        for g in geoms:
            box = _world_box(data, g, model.geom_size[g])
            lo, hi = verts.min(axis=0), verts.max(axis=0)
            centre = data.geom_xpos[g]
            assert np.all(centre >= lo - 0.005) and np.all(centre <= hi + 0.005), (link, centre, lo, hi)
            ratio = (hi - lo) / (box.max(axis=0) - box.min(axis=0))
            assert np.all(ratio > 0.75) and np.all(ratio < 4.0), (link, ratio)
            assert np.argmax(hi - lo) == np.argmax(box.max(axis=0) - box.min(axis=0)), (link, hi - lo)
            checked.append(link)
    # the trunk's box, and the thigh and calf of every leg (one box each, fused into their bodies)
    assert "trunk" in checked or "base" in checked
    assert sum(name.endswith(("thigh", "calf")) for name in checked) == 8, checked


def test_the_glb_holds_the_stl_mesh_turned_to_gltf_axes(cache):
    """The glb's vertices, turned back from glTF's +Y up, are the STL's (same bounds)."""
    import trimesh

    _, made = cache
    for stem in ("trunk", "thigh", "calf"):
        verts, faces = meshes.load_glb(made["glb"][stem].path)
        stl = trimesh.load(made["stl"][stem].path)
        assert len(faces) == made["glb"][stem].faces == len(stl.faces)
        np.testing.assert_allclose(verts.min(axis=0), stl.bounds[0], atol=1e-5)
        np.testing.assert_allclose(verts.max(axis=0), stl.bounds[1], atol=1e-5)
        np.testing.assert_allclose(stl.bounds, made["stl"][stem].bounds, atol=1e-5)


def test_a_broken_source_is_named_in_the_error(monkeypatch, tmp_path):
    broken = tmp_path / "calf.dae"
    broken.write_text("<COLLADA>not a mesh</COLLADA>")
    monkeypatch.setenv(meshes.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(meshes, "source_path", lambda stem: broken)
    meshes._simplified.cache_clear()
    try:
        with pytest.raises(meshes.MeshError, match=str(broken)):
            meshes.convert("stl", stems=("calf",))
    finally:
        meshes._simplified.cache_clear()
    assert not (tmp_path / "cache" / "stl" / "calf.stl").exists()


def test_the_render_model_falls_back_to_primitives(monkeypatch):
    def fail(fmt):
        raise meshes.MeshError("/somewhere/trunk.dae: could not be converted (test)")

    monkeypatch.setattr(meshes, "mesh_infos", fail)
    model, robot_drawn, note = render.render_model(())
    assert robot_drawn == "primitives" and "trunk.dae" in note
    assert not any(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in range(model.ngeom))


def test_the_cache_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(meshes.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert meshes.cache_dir("glb") == tmp_path / "legged_density_planner" / "meshes" / "glb"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert meshes.cache_dir("stl") == __import__("pathlib").Path(os.path.expanduser("~")) / ".cache" / \
        "legged_density_planner" / "meshes" / "stl"
    with pytest.raises(ValueError, match="obj"):
        meshes.cache_dir("obj")
