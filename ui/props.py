"""Properties the Mocap panel edits, stored in the .blend on the fused armature object.

``Object.skeleton_fusion`` (:class:`SF_TakeSettings`) holds the take's identity and summary,
the fusion parameters and the per-frame override rules, so they survive save/reload and the
next Re-fuse applies them. No computation here: ``operators.session.params_from_settings``
turns these into ``fusion.params.FusionParams``. The fusion parameters are generated from
``fusion.params.SPEC`` (``operators.param_props.annotate``), one property each.
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, PointerProperty, StringProperty)
from bpy.types import PropertyGroup

from ..fusion.joints import GROUPS, JOINT_SETS
from ..fusion.params import SPEC, preset_values
from ..operators import param_props

GROUP_ITEMS = [(g, g.replace("_", " ").title(), f"The joints of the {g.replace('_', ' ')} group")
               for g in GROUPS]


def _owner_settings(context):
    ob = getattr(context, "active_object", None)
    if ob is not None and ob.skeleton_fusion.is_take:
        return ob.skeleton_fusion
    return None


def _search_sensor(self, context, edit_text):
    s = _owner_settings(context)
    names = [x.name for x in s.sensors] if s else []
    return [n for n in names if edit_text.lower() in n.lower()] or names


def _search_joint(self, context, edit_text):
    s = _owner_settings(context)
    js = JOINT_SETS.get(s.joint_set) if s else None
    names = list(js.names) if js else []
    return [n for n in names if edit_text.lower() in n.lower()] or names


def _search_kw(fn):
    # StringProperty(search=...) exists since Blender 3.3; keep the add-on loadable anyway
    return {"search": fn} if bpy.app.version >= (3, 3, 0) else {}


class SF_OverrideRule(PropertyGroup):
    """Force or exclude one sensor for some joints over a range of scene frames."""
    enabled: BoolProperty(name="Enabled", default=True,
                          description="Apply this rule on the next Re-fuse")
    first: IntProperty(name="First", default=1,
                       description="First scene frame of the rule (inclusive)")
    last: IntProperty(name="Last", default=1,
                      description="Last scene frame of the rule (inclusive)")
    sensor: StringProperty(name="Sensor", default="",
                           description="The sensor (camera name) the rule forces or excludes",
                           **_search_kw(_search_sensor))
    mode: EnumProperty(name="Mode", default="force", items=[
        ("force", "Force", "Take these joints from this sensor in these frames"),
        ("exclude", "Exclude", "Never take these joints from this sensor in these frames")],
        description="Force the sensor, or exclude it from the choice")
    scope: EnumProperty(name="Joints", default="ALL", items=[
        ("ALL", "All", "Every joint"),
        ("GROUP", "Group", "The joints of one group (torso, head, an arm or a leg)"),
        ("JOINT", "Joint", "One joint"),
        ("LIST", "Bones", "The joints listed (the bones selected when the rule was added)")],
        description="Which joints the rule applies to")
    group: EnumProperty(name="Group", items=GROUP_ITEMS, default=GROUPS[0],
                        description="Joint group the rule applies to")
    joint: StringProperty(name="Joint", default="",
                          description="Joint the rule applies to (for 'Joint'), or a comma "
                                      "separated list of joints (for 'Bones')",
                          **_search_kw(_search_joint))


class SF_Sensor(PropertyGroup):
    """One sensor of the take, with whether the fusion uses it."""
    use: BoolProperty(name="Use", default=True,
                      description="Use this sensor in the fusion (Re-fuse to apply)")
    palette: StringProperty(name="Colour", default="",
                            description="Bone colour set used for joints from this sensor")
    coverage: FloatProperty(name="Faced", default=0.0, subtype='FACTOR', min=0.0, max=1.0,
                            description="Fraction of frames in which the actor faced this "
                                        "sensor (a fusion candidate)")
    time_offset_s: FloatProperty(
        name="Time Offset", default=0.0, soft_min=-10.0, soft_max=10.0, precision=3,
        step=1, unit='TIME_ABSOLUTE',
        description="Seconds added to this sensor's timestamps to put it on the take's "
                    "clock: the fusion's estimate, or your value when locked (Re-fuse to "
                    "apply)")
    lock_time_offset: BoolProperty(
        name="Lock", default=False,
        description="Use the time offset as given instead of estimating it from the "
                    "skeletons (Re-fuse to apply)")
    clock_source: StringProperty(
        name="Clock", default="",
        description="Where the time offset came from: recorded (shared clock), file "
                    "(take.json), user (locked), estimated (from the skeletons), unused")
    reg_state: StringProperty(name="Registration", default="",
                              description="reference, registered, refused (excluded from the "
                                          "fusion) or unreachable")
    reg_text: StringProperty(name="Registration Figures", default="",
                             description="Residual, inlier frames, depth bias and time offset "
                                         "of this sensor's registration, or why it was refused")


def _live_update(self, context):
    # a changed parameter re-fuses by itself when Live Re-fuse is on (debounced)
    from ..operators import live
    live.changed(self, context)


def _apply_preset(self, context):
    # every parameter but the method: a preset is a whole starting point, not a patch
    for name, value in preset_values(self.preset).items():
        if name != "method":
            setattr(self, name, value)


class SF_TakeSettings(PropertyGroup):
    """A fused take: what was imported, and the parameters of its next Re-fuse."""
    is_take: BoolProperty(name="Fused Take", default=False, options={'HIDDEN'},
                          description="This armature was made by Skeleton Fusion")
    take_name: StringProperty(name="Take", description="Name of the imported take")
    source: StringProperty(name="Source", subtype='NONE',
                           description="The take's files (JSON list), used to fuse again when "
                                       "the cached evidence is gone (after a reload)")
    joint_set: StringProperty(name="Joint Set", description="The take's joint set")
    fps: FloatProperty(name="FPS", default=30.0, description="The take's nominal frame rate")
    n_frames: IntProperty(name="Frames", description="Frames on the take's timeline")
    frame_start: IntProperty(name="Start Frame", default=1,
                             description="Scene frame of the take's first timeline frame")
    residuals_text: StringProperty(name="Registration",
                                   description="RMS registration residual per sensor pair over the fit's inliers, mm")
    warnings_text: StringProperty(name="Warnings",
                                  description="Warnings of the last fusion, one per line")
    last_fuse: StringProperty(name="Last Fuse",
                              description="How the current bake was computed, and how long")
    sensors: CollectionProperty(type=SF_Sensor, name="Sensors",
                                description="The take's sensors")
    sensors_index: IntProperty(name="Active Sensor", default=0,
                               description="Sensor highlighted in the list")
    # parameters
    preset: EnumProperty(name="Preset", items=param_props.preset_items(), default="default",
                         update=_apply_preset,
                         description="Set every parameter but the method to a named "
                                     "starting point (motion-dependent, as the paper says)")
    # + one property per fusion parameter (param_props.annotate, below the class)
    overrides: CollectionProperty(type=SF_OverrideRule, name="Overrides",
                                  description="Per-frame override rules, applied in order on "
                                              "the next Re-fuse (a later force wins)")
    overrides_index: IntProperty(name="Active Rule", default=0,
                                 description="The rule selected in the list")
    show_all_terms: BoolProperty(name="All Joints", default=False,
                                 description="Show the score terms of every joint, not only "
                                             "the active bone's")
    # the scene side: keys, markers, live Re-fuse
    n_frames_scene: IntProperty(name="Scene Frames", default=0,
                                description="Scene frames the baked action spans (the take "
                                            "resampled to the scene's frame rate)")
    keys_text: StringProperty(name="Keys", description="How many keys the last bake wrote")
    lean_keys: BoolProperty(name="Lean Keys", default=False, update=_live_update,
                            description="Key only what changed: drop every key the motion "
                                        "does not need, keeping every bone within the "
                                        "tolerance of the full bake (for editing by hand)")
    key_tolerance_m: FloatProperty(name="Key Tolerance", default=0.001, min=1e-5,
                                   soft_max=0.02, precision=4, subtype='DISTANCE',
                                   unit='LENGTH', update=_live_update,
                                   description="Lean Keys: the farthest any bone head or tail "
                                               "may move from the full bake")
    markers: EnumProperty(name="Markers", default='RANGES', update=_live_update, items=[
        ('RANGES', "Sensor Ranges", "One timeline marker per range of frames in which one "
                                    "sensor provides most joints (short ranges merged)"),
        ('NONE', "None", "No timeline markers (the panel's source strip still shows them)")],
        description="Timeline markers of this take (named after it; other takes' markers "
                    "are never touched)")
    live_refuse: BoolProperty(name="Live Re-fuse", default=False,
                              description="Re-fuse by itself shortly after sigma, rho or a "
                                          "tolerance changes (from the cached evidence; "
                                          "parameters that need the images still need the "
                                          "button)")


param_props.annotate(SF_TakeSettings, SPEC, update=_live_update)


def settings_pointer():
    return PointerProperty(type=SF_TakeSettings, name="Skeleton Fusion",
                           description="Skeleton Fusion take settings of a fused armature")


def register_handlers():
    # bone colours follow the current frame's source sensor (operators/bake.py)
    from ..operators import bake
    bake.register_handlers()


def unregister_handlers():
    from ..operators import bake
    bake.unregister_handlers()


classes = (SF_OverrideRule, SF_Sensor, SF_TakeSettings)
