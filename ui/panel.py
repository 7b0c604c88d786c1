"""3D View > Sidebar > Mocap: the active fused take, its parameters, the per-frame overrides
and, at the current frame, each joint's chosen sensor and score terms. Drawing only."""
import bpy
from bpy.types import Panel

from ..fusion.result import provenance_label

TERMS = ("R", "O", "D", "F", "S")


def _take(context):
    from ..operators.session import fused_armature
    return fused_armature(context)


class _MocapPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap"

    @classmethod
    def poll(cls, context):
        return context.scene is not None


class _TakeChildPanel(_MocapPanel):
    """A sub-panel of the take panel: drawn only while a fused take is active."""
    bl_parent_id = "SKELETON_FUSION_PT_take"

    @classmethod
    def poll(cls, context):
        return _take(context) is not None


class SKELETON_FUSION_PT_take(_MocapPanel, Panel):
    bl_idname = "SKELETON_FUSION_PT_take"
    bl_label = "Skeleton Fusion"

    def draw(self, context):
        layout = self.layout
        ob = _take(context)
        if ob is None:
            layout.label(text="No fused take in the scene", icon='INFO')
            layout.operator("import_scene.multikinect_fused", icon='IMPORT')
            return
        s = ob.skeleton_fusion
        col = layout.column(align=True)
        col.label(text=f"{s.take_name}  ({ob.name})", icon='ARMATURE_DATA')
        col.label(text=f"{s.joint_set}, {s.n_frames} frames at {s.fps:g} fps, "
                       f"from frame {s.frame_start}")
        layout.template_list("SKELETON_FUSION_UL_sensors", "", s, "sensors", s,
                             "sensors_index", rows=2)
        if 0 <= s.sensors_index < len(s.sensors):
            # the active sensor's clock: the estimate, or the user's locked value
            it = s.sensors[s.sensors_index]
            row = layout.row(align=True)
            row.label(text=f"{it.name} clock ({it.clock_source or 'recorded'})", icon='TIME')
            sub = row.row(align=True)
            sub.enabled = it.lock_time_offset
            sub.prop(it, "time_offset_s", text="")
            row.prop(it, "lock_time_offset", text="", icon='LOCKED' if it.lock_time_offset
                     else 'UNLOCKED')
        box = layout.box()
        box.label(text=f"Registration: {s.residuals_text}")
        if s.last_fuse:
            box.label(text=s.last_fuse, icon='TIME')
        if s.warnings_text:
            for line in s.warnings_text.splitlines()[:6]:
                box.label(text=line, icon='ERROR')


# icon per registration state of a sensor
REG_ICONS = {"reference": 'PIVOT_CURSOR', "registered": 'CHECKMARK', "refused": 'ERROR',
             "unreachable": 'UNLINKED', "not used": 'HIDE_ON'}


class SKELETON_FUSION_PT_registration(_TakeChildPanel, Panel):
    """Per sensor its registration state and figures: a refused sensor is excluded from
    the fusion, and the line says why."""
    bl_idname = "SKELETON_FUSION_PT_registration"
    bl_label = "Registration"

    def draw(self, context):
        layout = self.layout
        s = _take(context).skeleton_fusion
        col = layout.column(align=True)
        for it in s.sensors:
            st = it.reg_state or "registered"
            row = col.row(align=True)
            row.label(text=f"{it.name}: {st}", icon=REG_ICONS.get(st, 'QUESTION'))
            if it.reg_text:
                sub = col.row()
                sub.alert = st in ("refused", "unreachable")
                sub.label(text="    " + it.reg_text)


class SKELETON_FUSION_PT_params(_TakeChildPanel, Panel):
    bl_idname = "SKELETON_FUSION_PT_params"
    bl_label = "Parameters"

    def draw(self, context):
        from ..fusion.params import SPEC
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        s = _take(context).skeleton_fusion
        layout.prop(s, "preset")
        layout.prop(s, "method")
        col = layout.column(align=True)
        for p in SPEC:
            if p.panel:
                col.prop(s, p.name)
        layout.operator("skeleton_fusion.refuse", icon='FILE_REFRESH')


class SKELETON_FUSION_PT_params_advanced(_MocapPanel, Panel):
    """Every other fusion parameter of fusion.params.SPEC, by group."""
    bl_idname = "SKELETON_FUSION_PT_params_advanced"
    bl_label = "Advanced"
    bl_parent_id = "SKELETON_FUSION_PT_params"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return _take(context) is not None

    def draw(self, context):
        from ..fusion.params import SPEC
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        s = _take(context).skeleton_fusion
        shown = [p for p in SPEC if not p.panel and p.name != "method"]
        for group in dict.fromkeys(p.group for p in shown):
            col = layout.column(align=True, heading=group)
            for p in shown:
                if p.group == group:
                    col.prop(s, p.name)


class SKELETON_FUSION_PT_overrides(_TakeChildPanel, Panel):
    bl_idname = "SKELETON_FUSION_PT_overrides"
    bl_label = "Overrides"

    def draw(self, context):
        layout = self.layout
        s = _take(context).skeleton_fusion
        row = layout.row()
        row.template_list("SKELETON_FUSION_UL_overrides", "", s, "overrides", s,
                          "overrides_index", rows=3)
        col = row.column(align=True)
        op = col.operator("skeleton_fusion.override_add", text="", icon='ADD')
        op.range = 'FRAME'
        op = col.operator("skeleton_fusion.override_add", text="", icon='KEYFRAME')
        op.range = 'KEYS'
        op = col.operator("skeleton_fusion.override_add", text="", icon='PREVIEW_RANGE')
        op.range = 'PREVIEW'
        col.operator("skeleton_fusion.override_remove", text="", icon='REMOVE')
        from ..operators import session
        for k in session.rules_outside_take(s):
            layout.label(text=f"Rule {k} lies outside the take: it does nothing", icon='ERROR')
        if 0 <= s.overrides_index < len(s.overrides):
            r = s.overrides[s.overrides_index]
            box = layout.box()
            box.use_property_split = True
            row = box.row(align=True)
            row.prop(r, "first")
            row.prop(r, "last")
            box.prop(r, "sensor")
            box.prop(r, "mode")
            box.prop(r, "scope")
            if r.scope == 'GROUP':
                box.prop(r, "group")
            elif r.scope in ('JOINT', 'LIST'):
                box.prop(r, "joint")
        layout.operator("skeleton_fusion.refuse", icon='FILE_REFRESH')


class SKELETON_FUSION_PT_frame(_TakeChildPanel, Panel):
    bl_idname = "SKELETON_FUSION_PT_frame"
    bl_label = "Current Frame"

    def draw(self, context):
        from ..operators import bake, session
        layout = self.layout
        ob = _take(context)
        s = ob.skeleton_fusion
        frame = context.scene.frame_current
        src = bake.source_at(ob, frame)
        if src is None:
            layout.label(text=f"Frame {frame} is outside the take", icon='INFO')
            return
        t = session.take_frame_at(ob, frame)      # the scene may run at another rate
        sensors = list(ob.get("sf_sensors", []))
        names = list(ob.get("sf_joint_names", []))
        entry = session.cached(ob)
        result = entry["result"] if entry else None
        if result is not None and list(result.sensor_names) != sensors:
            result = None
        active = ob.data.bones.active
        layout.prop(s, "show_all_terms")
        show = names if s.show_all_terms or active is None else [active.name]
        if result is None:
            layout.label(text="Score terms: not in memory (file reopened, or undone past "
                              "the cache): Re-fuse to rebuild them", icon='INFO')
        for n in show:
            if n not in names:
                continue
            j = names.index(n)
            code = int(src[j])
            label = provenance_label(code, sensors)
            box = layout.box()
            box.label(text=f"{n}: {label}", icon='BONE_DATA')
            if result is None:
                continue
            grid = box.grid_flow(row_major=True, columns=len(TERMS) + 1, align=True)
            grid.label(text="")
            for k in TERMS:
                grid.label(text=k)
            for c, cname in enumerate(sensors):
                grid.label(text=("> " if c == code else "") + cname)
                for k in TERMS:
                    v = float(result.terms[k][c, t, j])
                    grid.label(text="-" if v != v else f"{v:.2f}")
        if result is not None and 0 <= t < result.n_frames:
            # why each sensor was (or was not) a candidate here: the gating's reason, and
            # whether its skeleton was used with left and right swapped back
            from ..fusion.engine.faces import REASONS
            col = layout.column(align=True)
            col.label(text="Sensors at this frame:")
            unm = getattr(result, "unmirrored", None)
            for c, cname in enumerate(sensors):
                reason = REASONS[int(result.face_reason[c, t])]
                reason = "no colour" if reason == "no_color" else reason.replace("_", " ")
                used = bool(result.faced[c, t])
                extra = ", swapped back" if unm is not None and unm[c, t] else ""
                col.label(text=f"{cname}: {'candidate' if used else 'not used'} "
                               f"({reason}{extra})",
                          icon='CHECKMARK' if used else 'X')
        if not s.show_all_terms:
            col = layout.column(align=True)
            col.label(text="Sources at this frame:")
            flow = col.grid_flow(columns=2, align=True)
            for j, n in enumerate(names):
                code = int(src[j])
                flow.label(text=f"{n}: " + provenance_label(code, sensors))


def _fmt(v, unit=""):
    return "-" if v is None else f"{v:.1f}{unit}"


class SKELETON_FUSION_PT_quality(_TakeChildPanel, Panel):
    """The robust method's quality figures, measured without ground truth: the take's
    summary and the current frame's worst joints (stored on the armature by the bake)."""
    bl_idname = "SKELETON_FUSION_PT_quality"
    bl_label = "Quality"

    def draw(self, context):
        from ..operators import bake
        layout = self.layout
        ob = _take(context)
        q = bake.quality_summary(ob)
        if not q:
            layout.label(text="Quality figures come with the Robust method", icon='INFO')
            return
        g = lambda k, s="mean": (q.get(k) or {}).get(s)          # noqa: E731
        bones = [v for v in (q.get("bone_std_mm") or {}).values() if v is not None]
        col = layout.column(align=True)
        col.label(text="Take (no ground truth):")
        col.label(text=f"Sensor disagreement {_fmt(g('disagreement_mm'), ' mm')} "
                       f"(p95 {_fmt(g('disagreement_mm', 'p95'), ' mm')})")
        col.label(text=f"Jitter {_fmt(g('jitter_mps2'), ' m/s²')}, bone length spread max "
                       f"{_fmt(max(bones) if bones else None, ' mm')}")
        col.label(text=f"Foot skate in contact "
                       f"{_fmt(q.get('skate_in_contact_mm_per_frame'), ' mm/frame')}, "
                       f"contact {_fmt(100 * (q.get('contact_fraction') or 0), ' %')}")
        col.label(text=f"Filled joint-frames {_fmt(100 * (q.get('filled_fraction') or 0), ' %')}")
        reg = q.get("registration_mm") or {}
        if any(v is not None for v in reg.values()):
            col.label(text="Registration: " + ", ".join(
                f"{k} {_fmt(v, ' mm')}" for k, v in reg.items() if v is not None))
        rows = bake.quality_at(ob, context.scene.frame_current)
        if rows is None:
            return
        col = layout.column(align=True)
        col.label(text=f"Frame {context.scene.frame_current}, worst joints:")
        for name, dis, jit, bone, filled in rows:
            col.label(text=f"{name}: disagreement {_fmt(dis if dis >= 0 else None, ' mm')}, "
                           f"jitter {_fmt(jit, ' m/s²')}" + (", filled" if filled else ""),
                      icon='ERROR' if filled or dis > 50 else 'BONE_DATA')


class SKELETON_FUSION_PT_scene(_TakeChildPanel, Panel):
    """How the take sits in the scene: keys, markers, live Re-fuse, and the source strip
    (which sensor provides most joints, range by range)."""
    bl_idname = "SKELETON_FUSION_PT_scene"
    bl_label = "Keys and Timeline"

    def draw(self, context):
        from ..operators import session
        layout = self.layout
        ob = _take(context)
        s = ob.skeleton_fusion
        ratio = session.frame_ratio(ob)
        col = layout.column(align=True)
        if abs(ratio - 1.0) > 1e-9:
            col.label(text=f"Take at {s.fps:g} fps resampled to the scene's "
                           f"{ob.get('sf_scene_fps', 0):g} fps", icon='TIME')
        if s.keys_text:
            col.label(text=s.keys_text, icon='KEYFRAME')
        col = layout.column()
        col.use_property_split = True
        col.prop(s, "lean_keys")
        sub = col.column()
        sub.active = s.lean_keys
        sub.prop(s, "key_tolerance_m")
        col.prop(s, "markers")
        col.prop(s, "live_refuse")
        ranges = session.source_strip(ob)
        if ranges:
            box = layout.box()
            box.label(text="Source strip (frames: sensor)")
            flow = box.grid_flow(columns=2, align=True)
            for first, last, name in ranges[:16]:
                flow.label(text=f"{first}-{last}: {name}")
            if len(ranges) > 16:
                box.label(text=f"... {len(ranges) - 16} more ranges")


classes = (SKELETON_FUSION_PT_take, SKELETON_FUSION_PT_registration, SKELETON_FUSION_PT_params,
           SKELETON_FUSION_PT_params_advanced, SKELETON_FUSION_PT_overrides,
           SKELETON_FUSION_PT_frame, SKELETON_FUSION_PT_quality, SKELETON_FUSION_PT_scene)
