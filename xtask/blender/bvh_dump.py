"""Run inside Blender: import a BVH the way FORMATS.md describes and dump the bone's world
rotation per frame as JSON.  Usage: blender -b --python bvh_dump.py -- IN.bvh OUT.json

Blender's BVH importer opens files with mode 'rU', which Blender's Python 3.11 rejects, so
`open` is wrapped to drop the 'U' first.  Blender's Python has no numpy: plain lists out."""
import builtins
import json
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
arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
scene = bpy.context.scene
bone = arm.pose.bones[0]
frames = []
for f in range(scene.frame_start, scene.frame_end + 1):
    scene.frame_set(f)
    m = (arm.matrix_world @ bone.matrix).to_3x3()
    frames.append([[m[i][j] for j in range(3)] for i in range(3)])
with _open(out_path, "w") as fh:
    json.dump({"fps": scene.render.fps / scene.render.fps_base, "bone": bone.name, "frames": frames}, fh)
