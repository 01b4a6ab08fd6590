"""Headless test of the GAMA 3D add-on on a stage output directory.

    BLENDER_USER_SCRIPTS=$(mktemp -d) blender -b --factory-startup --python-exit-code 1 \
        --python tools/blender/test_gama3d.py -- STAGE_DIR CAMERAS

Installs the add-on the way a user does (a zip of tools/blender/gama3d through
Preferences > Add-ons > Install, into BLENDER_USER_SCRIPTS), enables it, runs
its operator on STAGE_DIR, and checks the result against the stage's own
files, read here independently of the glTF: the frame range and rate
(staged/keypoints.csv, report/gait.json), the markers (gait.json's events),
the objects (the keypoints of the CSV, CAMERAS cameras, floor, treadmill,
the keyframe meshes one at a time, the footprints coloured by foot), every
keypoint's position at a frame (the CSV's), and a joint angle custom
property at that frame (report/angles.csv). Prints one line
"GAMA3D RESULT {json}" and exits non-zero on the first failed check.
"""
import csv
import json
import os
import sys
import tempfile
import time
import zipfile

import addon_utils
import bpy

argv = sys.argv[sys.argv.index("--") + 1:]
stage = os.path.abspath(argv[0])
n_cameras = int(argv[1])
here = os.path.dirname(os.path.abspath(__file__))
t_start = time.time()


def check(cond, what):
    if not cond:
        raise SystemExit("GAMA3D CHECK FAILED: " + what)


# Install from a zip, as a user would, and enable.
tmp = tempfile.mkdtemp(prefix="gama3d-")
zpath = os.path.join(tmp, "gama3d.zip")
with zipfile.ZipFile(zpath, "w") as z:
    z.write(os.path.join(here, "gama3d", "__init__.py"), "gama3d/__init__.py")
check(bpy.ops.preferences.addon_install(filepath=zpath, overwrite=True) == {"FINISHED"}, "addon_install")
addon_utils.modules_refresh()
check(bpy.ops.preferences.addon_enable(module="gama3d") == {"FINISHED"}, "addon_enable")
check(hasattr(bpy.types, "GAMA3D_PT_panel"), "the panel is registered")
# An empty scene; read_factory_settings also disables add-ons: enable again.
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("gama3d", default_set=True)
check(hasattr(bpy.ops.gama3d, "import_stage"), "the operator is registered after the reset")

r = bpy.ops.gama3d.import_stage(directory=stage)
check(r == {"FINISHED"}, "import_stage returned %s" % r)
scene = bpy.context.scene

# The stage's own files.
rows = list(csv.DictReader(open(os.path.join(stage, "staged", "keypoints.csv"))))
frames = sorted({int(r["frame"]) for r in rows})
gait = json.load(open(os.path.join(stage, "report", "gait.json")))
fps = gait["input"]["fps"]
t_first = min(float(r["time_s"]) for r in rows)
check(scene.render.fps == round(fps), "scene fps %d, trial %.3f" % (scene.render.fps, fps))
check((scene.frame_start, scene.frame_end) == (frames[0], frames[-1]),
      "frame range %d..%d, keypoints.csv %d..%d" % (scene.frame_start, scene.frame_end, frames[0], frames[-1]))

want = sorted(("%s_%s" % (e["event"], "L" if e["side"] == "left" else "R"),
               frames[0] + round((e["t"] - t_first) * fps)) for e in gait["events"])
got = sorted((m.name, m.frame) for m in scene.timeline_markers)
check(len(got) == len(gait["events"]) and got == want, "markers %s, gait.json %s" % (got, want))

names = {r["name"] for r in rows}
objs = bpy.data.objects
for n in sorted(names) + ["floor", "treadmill", "gama3d_trial"]:
    check(n in objs, "object %s" % n)
cams = [o for o in objs if o.type == "CAMERA"]
check(len(cams) == n_cameras, "%d cameras, want %d" % (len(cams), n_cameras))
bones = [o for o in objs if o.name.startswith("bone_")]
meshes = sorted((o for o in objs if o.name.startswith("mesh_")), key=lambda o: o.name)
feet = [o for o in objs if o.name.startswith("footprint_")]

# Every keypoint at a frame in the middle, as in the CSV.
f = frames[len(frames) // 2]
scene.frame_set(f)
err = 0.0
for r in rows:
    if int(r["frame"]) != f:
        continue
    p = objs[r["name"]].matrix_world.translation
    err = max(err, max(abs(p[i] - float(r[c])) for i, c in enumerate("xyz")))
check(err < 1e-5, "keypoints at frame %d are %.2e m from keypoints.csv" % (f, err))

# A joint angle as an animated custom property.
angles = {int(a["frame"]): a for a in csv.DictReader(open(os.path.join(stage, "report", "angles.csv")))}
holder = objs["gama3d_trial"]
col = "l_knee_flexion_deg"
check(col in holder.keys(), "custom property %s" % col)
check(holder.animation_data.action.fcurves.find('["%s"]' % col) is not None, "fcurve of %s" % col)
angle_err = abs(holder[col] - float(angles[f][col]))
check(angle_err < 1e-3, "%s at frame %d: %.4f, angles.csv %s" % (col, f, holder[col], angles[f][col]))

# Keyframe meshes one at a time; footprints coloured by foot.
shown = []
for fr in (frames[0], f, frames[-1]):
    scene.frame_set(fr)
    shown.append(sum(1 for o in meshes if not o.hide_viewport))
if meshes:
    check(shown == [1, 1, 1], "keyframe meshes shown at first/middle/last frame: %s" % shown)
for o in feet:
    side = o["gaitrig"]["side"]
    want_rgb = (0.16, 0.45, 0.95) if side == "left" else (0.95, 0.30, 0.20)
    check(all(abs(o.color[i] - want_rgb[i]) < 1e-3 for i in range(3)), "%s colour %s" % (o.name, tuple(o.color)))
    check(o.name.startswith("footprint_L") == (side == "left"), "%s is %s" % (o.name, side))

result = {
    "blender": bpy.app.version_string, "fps": scene.render.fps, "frames": [scene.frame_start, scene.frame_end],
    "markers": len(got), "cameras": len(cams), "bones": len(bones), "meshes": len(meshes), "footprints": len(feet),
    "checked_frame": f, "keypoint_max_error_m": err, "angle_error_deg": angle_err, "seconds": time.time() - t_start,
}
print("GAMA3D RESULT " + json.dumps(result))
