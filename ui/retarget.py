"""Retarget panel: the character's bone map (a UI list, editable, saved and loaded as JSON
presets), the retarget options and the motion export. Stored on the character's object as
``Object.skeleton_fusion_retarget``; operators/retarget.py does the work."""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, IntProperty,
                       PointerProperty, StringProperty)
from bpy.types import Panel, PropertyGroup, UIList

from ..fusion.retarget import SEGMENTS
from ..operators.retarget import RETARGET_OPTIONS, annotate_options

SEGMENT_ITEMS = [("NONE", "-", "Not mapped: the bone keeps its rest pose")] + [
    (s, s.replace("_", " ").title(),
     f"Driven by the source's {s.replace('_', ' ')} segment") for s in SEGMENTS]


def _search_armature(self, context, edit_text):
    names = [o.name for o in context.scene.objects if o.type == 'ARMATURE']
    return [n for n in names if edit_text.lower() in n.lower()] or names


def _search_kw(fn):
    return {"search": fn} if bpy.app.version >= (3, 3, 0) else {}


class SF_BoneMapItem(PropertyGroup):
    """One bone of the character and the source segment that drives it."""
    bone: StringProperty(name="Bone", description="Bone of the character")
    segment: EnumProperty(name="Segment", items=SEGMENT_ITEMS, default="NONE",
                          description="Body segment of the source that drives this bone")


class SF_RetargetSettings(PropertyGroup):
    """A character's retarget settings: its bone map and the options of the next run."""
    bone_map: CollectionProperty(type=SF_BoneMapItem, name="Bone Map",
                                 description="Every bone of the character and its segment")
    bone_map_index: IntProperty(name="Active Bone", default=0,
                                description="Bone highlighted in the list")
    rig_kind: StringProperty(name="Rig", default="",
                             description="Naming scheme the map was detected from")
    only_mapped: BoolProperty(name="Mapped Only", default=True,
                              description="List only the bones that are mapped")
    source: StringProperty(name="Source", default="",
                           description="Armature whose motion is retargeted (empty: the "
                                       "scene's fused take)", **_search_kw(_search_armature))
    # + one property per retarget option (annotate_options, below the class)
    export_format: EnumProperty(name="Format", default='FBX',
                                items=[('FBX', "FBX", "Autodesk FBX"),
                                       ('BVH', "BVH", "Biovision BVH, Y up")],
                                description="Export file format")
    bvh_unit: EnumProperty(name="BVH Unit", default='M',
                           items=[('M', "Metres", ""), ('CM', "Centimetres", ""),
                                  ('MM', "Millimetres", "")],
                           description="Length unit of exported BVH files")


annotate_options(SF_RetargetSettings)


class SKELETON_FUSION_UL_bone_map(UIList):
    """The character's bones and the source segment driving each"""
    bl_idname = "SKELETON_FUSION_UL_bone_map"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text=item.bone, icon='BONE_DATA')
        row.prop(item, "segment", text="")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        flags = [self.bitflag_filter_item] * len(items)
        if data.only_mapped:
            flags = [self.bitflag_filter_item if it.segment != 'NONE' else 0 for it in items]
        if self.filter_name:
            f = self.filter_name.lower()
            flags = [fl if f in it.bone.lower() else 0 for fl, it in zip(flags, items)]
        return flags, []


class SKELETON_FUSION_PT_retarget(Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap"
    bl_idname = "SKELETON_FUSION_PT_retarget"
    bl_label = "Retarget and Export"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        ob = context.active_object
        return ob is not None and ob.type == 'ARMATURE'

    def draw(self, context):
        layout = self.layout
        ob = context.active_object
        st = ob.skeleton_fusion_retarget
        is_take = ob.skeleton_fusion.is_take
        if not is_take:
            col = layout.column(align=True)
            col.label(text=f"Character: {ob.name}" + (f" ({st.rig_kind})" if st.rig_kind else ""),
                      icon='ARMATURE_DATA')
            col.prop(st, "source")
            row = layout.row()
            row.template_list("SKELETON_FUSION_UL_bone_map", "", st, "bone_map", st,
                              "bone_map_index", rows=6)
            col = row.column(align=True)
            col.operator("skeleton_fusion.bone_map_detect", text="", icon='VIEWZOOM')
            col.operator("skeleton_fusion.bone_map_load", text="", icon='FILE_FOLDER')
            col.operator("skeleton_fusion.bone_map_save", text="", icon='FILE_TICK')
            layout.prop(st, "only_mapped")
            if not st.bone_map:
                layout.label(text="No map yet: detected from bone names on retarget",
                             icon='INFO')
            col = layout.column(align=True)
            for name, *_ in RETARGET_OPTIONS:
                col.prop(st, name)
            op = layout.operator("skeleton_fusion.retarget", icon='ARMATURE_DATA')
            op.source = st.source
            op.target = ob.name
            for name, *_ in RETARGET_OPTIONS:
                setattr(op, name, getattr(st, name))
        box = layout.box()
        box.label(text="Export the active action", icon='EXPORT')
        row = box.row(align=True)
        row.prop(st, "export_format", expand=True)
        if st.export_format == 'BVH':
            box.prop(st, "bvh_unit")
        op = box.operator("skeleton_fusion.export_motion", icon='EXPORT')
        op.object = ob.name
        op.format = st.export_format
        op.bvh_unit = st.bvh_unit


def settings_pointer():
    return PointerProperty(type=SF_RetargetSettings, name="Skeleton Fusion Retarget",
                           description="Bone map and retarget options of a character")


classes = (SF_BoneMapItem, SF_RetargetSettings, SKELETON_FUSION_UL_bone_map,
           SKELETON_FUSION_PT_retarget)
