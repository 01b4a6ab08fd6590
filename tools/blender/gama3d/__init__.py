# GAMA 3D: the gait trial of a gaitrig stage output directory in Blender.
#
# One operator (File > Import > gaitrig stage, or the GAMA 3D tab of the 3D
# view's sidebar, or bpy.ops.gama3d.import_stage(directory=...)) imports
# <stage>/report/trial.glb (written by `gaitstage run`, format gaitrig.trial,
# see crates/viz/src/glb.rs) and adds what glTF has no place for, from the
# file's scene.extras.gaitrig:
#   - the scene's rate from the trial, and its frame range: Blender frame
#     numbers are the trial's frame numbers (every key on its frame);
#   - a timeline marker per gait event (IC, FF, HR, CIC, TO, FA), named with
#     the foot: IC_L, TO_R, ...;
#   - the joint angles (and footprint contact %) as animated custom
#     properties of the empty "gama3d_trial", so they are curves in the
#     graph editor;
#   - the footprints coloured by foot (left blue, right red), shown during
#     their stance; each keyframe mesh shown only while it is the current one;
#   - a side panel with the spatio-temporal parameters and the events.
# Works with Debian 12's Blender 3.4 (its glTF importer needs python3-numpy).
bl_info = {
    "name": "GAMA 3D (gaitrig stage import)",
    "author": "gaitrig",
    "version": (1, 0, 0),
    "blender": (3, 4, 0),
    "location": "File > Import > gaitrig stage; View3D > Sidebar > GAMA 3D",
    "description": "Import a gaitrig stage output directory: skeleton, meshes, footprints, cameras, events, joint angles, parameters",
    "category": "Import-Export",
}

import json
import os
import struct

import bpy
from bpy.props import StringProperty

TRIAL_FORMAT = "gaitrig.trial"
TRIAL_VERSION = 1
HOLDER = "gama3d_trial"
FOOT_RGBA = {"left": (0.16, 0.45, 0.95, 1.0), "right": (0.95, 0.30, 0.20, 1.0)}


class StageError(Exception):
    """A stage directory that cannot be imported; the message names the file."""


def read_glb_json(path):
    """The JSON chunk of a GLB (no buffers): the extras are needed before the import."""
    with open(path, "rb") as f:
        head = f.read(20)
        if len(head) < 20:
            raise StageError("not a GLB file (too short): %s" % path)
        magic, version, _length, clen, ctype = struct.unpack("<IIIII", head)
        if magic != 0x46546C67 or version != 2 or ctype != 0x4E4F534A:
            raise StageError("not a glTF 2.0 binary: %s" % path)
        return json.loads(f.read(clen))


def trial_extras(doc, path):
    scenes = doc.get("scenes") or [{}]
    g = (scenes[doc.get("scene", 0)].get("extras") or {}).get("gaitrig")
    if not g:
        raise StageError("no scene.extras.gaitrig (not written by gaitstage run?): %s" % path)
    if g.get("format") != TRIAL_FORMAT or g.get("version") != TRIAL_VERSION:
        raise StageError("format %r version %r, this add-on reads %s version %d: %s"
                         % (g.get("format"), g.get("version"), TRIAL_FORMAT, TRIAL_VERSION, path))
    return g


def _gaitrig(obj):
    g = obj.get("gaitrig")
    return g.to_dict() if hasattr(g, "to_dict") else (g or {})


def _interp_value(name):
    return bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[name].value


def set_curve(action, data_path, frames, values, interpolation="LINEAR"):
    """One fcurve with all its points at once (keyframe_insert per frame is slow)."""
    fc = action.fcurves.find(data_path) or action.fcurves.new(data_path)
    fc.keyframe_points.clear()
    fc.keyframe_points.add(len(frames))
    fc.keyframe_points.foreach_set("co", [c for fv in zip(frames, values) for c in fv])
    fc.keyframe_points.foreach_set("interpolation", [_interp_value(interpolation)] * len(frames))
    fc.update()
    return fc


def snap_actions(actions, first):
    """Puts every key on its trial frame: the importer places glTF time t at
    t * fps, a fraction off a whole frame where the recorded frame times
    jitter; key x goes to first + round(x), so that Blender frame n is trial
    frame n exactly."""
    for act in actions:
        for fc in act.fcurves:
            for kp in fc.keyframe_points:
                d = first + round(kp.co.x) - kp.co.x
                kp.co.x += d
                kp.handle_left.x += d
                kp.handle_right.x += d
            fc.update()


def import_stage(context, stage_dir):
    glb = os.path.join(stage_dir, "report", "trial.glb")
    if not os.path.isfile(glb):
        raise StageError("no report/trial.glb in the stage directory: %s" % glb)
    g = trial_extras(read_glb_json(glb), glb)
    scene = context.scene
    fps = float(g.get("fps") or 60.0)
    # The importer puts glTF time t at frame t * scene fps: set the rate first.
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / fps
    first = int(g.get("first_frame") or 0)
    last = int(g.get("last_frame") if g.get("last_frame") is not None else first)

    before = set(bpy.data.actions)
    # import_shading="NORMALS" crashes Debian's importer with numpy 1.24; SMOOTH does not.
    bpy.ops.import_scene.gltf(filepath=glb, import_shading="SMOOTH")
    snap_actions([a for a in bpy.data.actions if a not in before], first)

    scene.frame_start = first
    scene.frame_end = max(last, first + 1)
    frame_of = lambda t: first + int(round(t * fps))

    # Events -> timeline markers.
    for m in list(scene.timeline_markers):
        scene.timeline_markers.remove(m)
    for ev in g.get("events", []):
        scene.timeline_markers.new(ev["marker"], frame=frame_of(ev["t_s"]))

    # Parameters and animated series on one empty.
    holder = bpy.data.objects.get(HOLDER) or bpy.data.objects.new(HOLDER, None)
    if holder.name not in scene.collection.objects:
        scene.collection.objects.link(holder)
    holder["gama3d_parameters"] = json.dumps(g.get("parameters", []))
    for p in g.get("parameters", []):
        key = p["key"] + ("_" + p["side"] if p.get("side") else "")
        holder[key] = float(p["value"])
    series = g.get("series", {})
    ts = series.get("t_s", [])
    if ts:
        holder.animation_data_create()
        act = holder.animation_data.action or bpy.data.actions.new("gama3d_series")
        holder.animation_data.action = act
        for name, vals in series.items():
            if name == "t_s":
                continue
            pts = [(frame_of(t), v) for t, v in zip(ts, vals) if v is not None]
            if not pts:
                continue
            holder[name] = float(pts[0][1])
            set_curve(act, '["%s"]' % name, [p[0] for p in pts], [p[1] for p in pts])
        # ID properties set from Python do not tag the depsgraph.
        holder.update_tag()

    # Shown only on their span: real visibility keys besides the glTF's scale 0/1.
    objs = [o for o in scene.objects if "gaitrig" in o]
    for o in objs:
        info = _gaitrig(o)
        kind = info.get("kind")
        if kind == "footprint":
            rgba = FOOT_RGBA.get(info.get("side"), (0.8, 0.8, 0.8, 1.0))
            o.color = rgba
            for slot in o.material_slots:
                if slot.material:
                    slot.material.diffuse_color = rgba
        if kind not in ("keyframe_mesh", "footprint"):
            continue
        t0, t1 = info.get("visible_from_s") or 0.0, info.get("visible_until_s")
        keys = [(scene.frame_start, 1.0 if t0 > 0 else 0.0)]
        if t0 > 0:
            keys.append((frame_of(t0), 0.0))
        if t1 is not None:
            keys.append((frame_of(t1), 1.0))
        if o.animation_data is None:
            o.animation_data_create()
        act = o.animation_data.action or bpy.data.actions.new("gama3d_vis_" + o.name)
        o.animation_data.action = act
        for path in ("hide_viewport", "hide_render"):
            set_curve(act, path, [k[0] for k in keys], [k[1] for k in keys], "CONSTANT")

    scene["gama3d_stage_dir"] = stage_dir
    scene.frame_set(scene.frame_start)
    return {"glb": glb, "fps": fps, "frames": (scene.frame_start, scene.frame_end), "objects": len(objs),
            "markers": len(scene.timeline_markers)}


class GAMA3D_OT_import_stage(bpy.types.Operator):
    """Import a gaitrig stage output directory (report/trial.glb)"""
    bl_idname = "gama3d.import_stage"
    bl_label = "Import gaitrig stage"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(name="Stage directory", subtype="DIR_PATH")

    def execute(self, context):
        try:
            info = import_stage(context, bpy.path.abspath(self.directory))
        except (StageError, OSError, ValueError) as e:
            self.report({"ERROR"}, "GAMA 3D: %s" % e)
            return {"CANCELLED"}
        self.report({"INFO"}, "GAMA 3D: imported %(glb)s (%(objects)d objects, %(markers)d events, %(fps)g fps)" % info)
        return {"FINISHED"}

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class GAMA3D_OT_jump(bpy.types.Operator):
    """Go to this event"""
    bl_idname = "gama3d.jump"
    bl_label = "Go to frame"
    frame: bpy.props.IntProperty()

    def execute(self, context):
        context.scene.frame_set(self.frame)
        return {"FINISHED"}


class GAMA3D_PT_panel(bpy.types.Panel):
    bl_label = "GAMA 3D"
    bl_idname = "GAMA3D_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "GAMA 3D"

    def draw(self, context):
        lay = self.layout
        lay.operator(GAMA3D_OT_import_stage.bl_idname, icon="IMPORT")
        scene = context.scene
        if "gama3d_stage_dir" not in scene:
            return
        lay.label(text=os.path.basename(scene["gama3d_stage_dir"].rstrip("/")) or scene["gama3d_stage_dir"])
        holder = bpy.data.objects.get(HOLDER)
        if holder is not None and "gama3d_parameters" in holder:
            box = lay.box()
            box.label(text="Spatio-temporal parameters")
            for p in json.loads(holder["gama3d_parameters"]):
                sd = " ± %.3f" % p["sd"] if p.get("sd") is not None else ""
                box.label(text="%s: %.3f%s" % (p["label"], p["value"], sd))
            box = lay.box()
            box.label(text="Joint angles now")
            for k in holder.keys():
                if k.endswith("_deg"):
                    box.label(text="%s: %.1f" % (k, holder[k]))
        box = lay.box()
        box.label(text="Events")
        for m in sorted(scene.timeline_markers, key=lambda m: m.frame):
            op = box.operator(GAMA3D_OT_jump.bl_idname, text="%5d  %s" % (m.frame, m.name), icon="MARKER")
            op.frame = m.frame


def menu_import(self, context):
    self.layout.operator(GAMA3D_OT_import_stage.bl_idname, text="gaitrig stage (report/trial.glb)")


classes = (GAMA3D_OT_import_stage, GAMA3D_OT_jump, GAMA3D_PT_panel)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
