"""Run inside Blender: import a BVH the way FORMATS.md describes and dump every bone's world
rotation per frame as JSON.  Usage: blender -b --python bvh_dump.py -- IN.bvh OUT.json

Blender's BVH importer opens files with mode 'rU', which Blender's Python 3.11 rejects, so
`open` is wrapped to drop the 'U' first.  Blender's Python has no numpy: plain lists out.
The JSON is written to OUT.json.part and renamed, so a failed run leaves no half file."""
import builtins
import json
import os
import sys

_open = builtins.open


def _open_no_u(file, mode="r", *args, **kwargs):
    return _open(file, mode.replace("U", ""), *args, **kwargs)


builtins.open = _open_no_u

import bpy  # noqa: E402

argv = sys.argv[sys.argv.index("--") + 1:]
bvh_path, out_path = argv[0], argv[1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=bvh_path, rotate_mode="NATIVE", axis_forward="-Z", axis_up="Y",
                        update_scene_fps=True, update_scene_duration=True)
arms = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
scene = bpy.context.scene
bones = {}
if arms:
    arm = arms[0]
    for b in arm.pose.bones:
        bones[b.name] = []
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        for b in arm.pose.bones:
            m = (arm.matrix_world @ b.matrix).to_3x3()
            bones[b.name].append([[m[i][j] for j in range(3)] for i in range(3)])
part = out_path + ".part"
with _open(part, "w") as fh:
    json.dump({"fps": scene.render.fps / scene.render.fps_base, "bones": bones}, fh)
os.replace(part, out_path)
