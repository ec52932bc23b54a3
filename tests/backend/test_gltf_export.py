"""The glb export: Khronos' validator finds no error, and the file read back with pygltflib holds the
session's skeleton, keyframes and world rotations (the node hierarchy composed by hand)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from backend.export.gltf import glb_bytes, quat_to_gltf, to_gltf
from fusion.math import quaternion as qt
from tests.backend.export_helpers import synthetic_processed

REPO = Path(__file__).resolve().parents[2]


def _validator() -> Path | None:
    env = os.environ.get("IMUCAP_GLTF_VALIDATOR")
    for cand in ([Path(env)] if env else []) + [REPO / "node_modules" / "gltf-validator"]:
        if (cand / "package.json").is_file():
            return cand
    return None


@pytest.fixture(scope="module")
def session():
    p = synthetic_processed()
    return p, glb_bytes(p)


def _accessor(g: gl.GLTF2, blob: bytes, i: int) -> np.ndarray:
    a = g.accessors[i]
    v = g.bufferViews[a.bufferView]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a.type]
    dtype = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[a.componentType]
    off = (v.byteOffset or 0) + (a.byteOffset or 0)
    return np.frombuffer(blob, dtype, a.count * width, off).reshape(a.count, width).astype(float)


def test_the_axes_map_enu_z_up_to_gltf_y_up():
    # imucap forward (x), left (y), up (z) -> glTF +Z, +X, +Y
    np.testing.assert_array_equal(to_gltf(np.eye(3)), [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    # a quarter turn to the left about imucap's up is a quarter turn about glTF's +Y
    q = qt.from_rotvec([0, 0, np.pi / 2])
    np.testing.assert_allclose(quat_to_gltf(q), [0, np.sin(np.pi / 4), 0, np.cos(np.pi / 4)], atol=1e-12)
    v = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(to_gltf(qt.rotate(q, v)), qt.rotate(qt.from_xyzw(quat_to_gltf(q)), to_gltf(v)))


def test_khronos_validator_finds_no_error(session, tmp_path):
    pkg = _validator()
    if pkg is None or shutil.which("node") is None:
        pytest.skip(
            "gltf-validator not found: set IMUCAP_GLTF_VALIDATOR to the npm package's folder "
            "(npm install gltf-validator) or install it in node_modules/ under the repo; node must be on PATH"
        )
    f = tmp_path / "take.glb"
    f.write_bytes(session[1])
    js = (
        "const v=require(process.argv[1]);const b=require('fs').readFileSync(process.argv[2]);"
        "v.validateBytes(new Uint8Array(b)).then(r=>console.log(JSON.stringify(r.issues)))"
        ".catch(e=>{console.error(e);process.exit(3)})"
    )
    out = subprocess.run(["node", "-e", js, str(pkg), str(f)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    issues = json.loads(out.stdout)
    print("gltf-validator:", issues["numErrors"], "errors,", issues["numWarnings"], "warnings")
    assert issues["numErrors"] == 0, issues["messages"]


def test_read_back_names_keyframes_and_world_rotations(session):
    p, data = session
    g = gl.GLTF2.load_from_bytes(data)
    blob = g.binary_blob()
    assert g.asset.generator == "imucap" and g.asset.version == "2.0"
    names = [n.name for n in g.nodes]
    assert names[: len(p.segments)] == list(p.segments)
    (anim,) = g.animations
    assert len(anim.samplers) == len(p.segments) + 1  # root translation + every rotation
    times = _accessor(g, blob, anim.samplers[0].input)
    assert len(times) == len(p.t)
    np.testing.assert_allclose(times[:, 0], p.t, atol=1e-6)
    rot = {
        ch.target.node: _accessor(g, blob, anim.samplers[ch.sampler].output)
        for ch in anim.channels
        if ch.target.path == "rotation"
    }
    (trans,) = [
        _accessor(g, blob, anim.samplers[c.sampler].output)
        for c in anim.channels
        if c.target.path == "translation"
    ]
    assert sorted(rot) == list(range(len(p.segments)))
    parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}
    order = [i for i in range(len(p.segments)) if i not in parent]  # breadth first from the root
    for i in order:
        order += g.nodes[i].children or []
    assert sorted(order) == list(range(len(p.segments)))
    for k in (0, 37, len(p.t) - 1):
        world_q, world_p = {}, {}
        for i in order:
            local = qt.normalize(qt.from_xyzw(rot[i][k]))
            if i not in parent:
                world_q[i], world_p[i] = local, trans[k]
            else:
                world_q[i] = qt.mul(world_q[parent[i]], local)
                offset = np.array(g.nodes[i].translation)
                world_p[i] = world_p[parent[i]] + qt.rotate(world_q[parent[i]], offset)
        for i, s in enumerate(p.segments):
            want = quat_to_gltf(p.q_world_segment[k, i])
            got = qt.as_xyzw(world_q[i])
            assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-5, (s, k)
            np.testing.assert_allclose(world_p[i], to_gltf(p.p_world_joint[k, i]), atol=1e-5, err_msg=s)


def test_the_skinned_figure_has_a_box_per_bone(session):
    p, data = session
    g = gl.GLTF2.load_from_bytes(data)
    (skin,) = g.skins
    assert skin.joints == list(range(len(p.segments)))
    prim = g.meshes[0].primitives[0]
    assert g.accessors[prim.attributes.POSITION].count == 8 * len(p.segments)
    ibm = _accessor(g, g.binary_blob(), skin.inverseBindMatrices).reshape(-1, 4, 4)
    assert np.allclose(ibm[0, 3, :3], 0.0)  # the root's joint is at the origin at rest


def test_markers_are_the_animation_s_extras():
    p = synthetic_processed(frames=10)
    marks = [{"t_s": 0.05, "label": "jump"}, {"t_s": "x"}, {"t_s": 0.1, "label": ""}]
    g = gl.GLTF2.load_from_bytes(glb_bytes(p, markers=marks))
    assert g.animations[0].extras["markers"] == [
        {"t_s": 0.05, "label": "jump"},
        {"t_s": 0.1, "label": "marker"},
    ]
    assert not gl.GLTF2.load_from_bytes(glb_bytes(p)).animations[0].extras
