"""UI lists of the Mocap panel: the take's sensors and the per-frame override rules."""
import bpy
from bpy.types import UIList


class SKELETON_FUSION_UL_sensors(UIList):
    """The take's sensors: use in the fusion, faced coverage"""
    bl_idname = "SKELETON_FUSION_UL_sensors"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        row = layout.row(align=True)
        row.prop(item, "use", text="")
        row.label(text=item.name, icon='OUTLINER_OB_CAMERA')
        sub = row.row()
        sub.alignment = 'RIGHT'
        sub.label(text=f"faced {100 * item.coverage:.0f} %")


class SKELETON_FUSION_UL_overrides(UIList):
    """Per-frame override rules, applied in order on the next Re-fuse"""
    bl_idname = "SKELETON_FUSION_UL_overrides"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        rng = f"{item.first}" if item.first == item.last else f"{item.first}-{item.last}"
        if item.scope == 'ALL':
            who = "all"
        elif item.scope == 'GROUP':
            who = item.group
        else:
            who = item.joint or "?"
        row.label(text=f"{rng}  {item.mode} {item.sensor or '?'}  ({who})",
                  icon='PINNED' if item.mode == 'force' else 'CANCEL')


classes = (SKELETON_FUSION_UL_sensors, SKELETON_FUSION_UL_overrides)
