"""Import a BVH or a glb into real Blender (``bpy``, Blender as a Python module) and write what
Blender made of it as JSON: the armature's bones, their rest matrices, the action's frame range
and every bone's world matrix at some frames.

Run in a process of its own (bpy is a whole Blender: it is kept out of the pytest process)::

    python tests/backend/blender_import.py bvh|glb FILE FPS OUT.json FRAME [FRAME ...]

Axes: both importers turn a Y-up file into Blender's Z-up world; the BVH importer is given its
defaults explicitly (``axis_forward="-Z"``, ``axis_up="Y"``: the BVH's +Z, the figure's forward,
becomes Blender's -Y, the way Blender's figures face), the glTF importer has no axis option
(glTF +Y up -> +Z, +Z forward -> -Y). FPS: the scene's frame rate, set before the import so a
take's frames land on whole Blender frames (the BVH importer is also told not to rescale time).
"""

from __future__ import annotations

import json
import sys

import bpy


def _matrix(m) -> list[list[float]]:
    return [list(row) for row in m]


def _import(kind: str, path: str, fps: int) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = fps
    bpy.context.scene.render.fps_base = 1.0
    if kind == "bvh":
        result = bpy.ops.import_anim.bvh(
            filepath=path,
            axis_forward="-Z",
            axis_up="Y",
            global_scale=1.0,
            frame_start=1,
            use_fps_scale=False,
            update_scene_fps=False,
            update_scene_duration=True,
            rotate_mode="NATIVE",
        )
    else:
        result = bpy.ops.import_scene.gltf(filepath=path)
    if "FINISHED" not in result:
        raise RuntimeError(f"Blender's {kind} importer answered {result}")


def describe(kind: str, path: str, fps: int, frames: list[int]) -> dict:
    """What Blender made of the file: bones (armature order), parents, rest and posed world
    matrices (4x4, Blender's world: z up, the figure facing -y), the action's frame range."""
    _import(kind, path, fps)
    arms = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        raise RuntimeError(f"{len(arms)} armatures after the import, expected 1")
    arm = arms[0]
    bones = arm.data.bones
    action = arm.animation_data.action if arm.animation_data else None
    scene = bpy.context.scene
    out = {
        "bones": [b.name for b in bones],
        "parents": {b.name: b.parent.name if b.parent else None for b in bones},
        "rest": {b.name: _matrix(arm.matrix_world @ b.matrix_local) for b in bones},
        "rest_tail": {b.name: list(arm.matrix_world @ b.tail_local) for b in bones},
        "frame_range": list(action.frame_range) if action else None,
        "scene_frames": [scene.frame_start, scene.frame_end],
        "posed": {},
    }
    for f in frames:
        scene.frame_set(f)
        out["posed"][str(f)] = {pb.name: _matrix(arm.matrix_world @ pb.matrix) for pb in arm.pose.bones}
    return out


def main(argv: list[str]) -> int:
    if len(argv) < 5 or argv[0] not in ("bvh", "glb"):
        print(__doc__, file=sys.stderr)
        return 2
    kind, path, fps, out = argv[0], argv[1], int(argv[2]), argv[3]
    frames = [int(f) for f in argv[4:]]
    with open(out, "w") as fh:
        json.dump(describe(kind, path, fps, frames), fh)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
