"""The override rules drawn over the Timeline and the Dope Sheet: one coloured band per
enabled rule of the active fused take (green: force, red: exclude) along the top of the
editor, labelled with the sensor, so the spans the rules cover are visible while scrubbing.
Drawing only: the spans come from ``operators.overrides.rule_spans``."""
import bpy

_handles = []
BAND_PX = 6
COLOURS = {"force": (0.25, 0.8, 0.35, 0.55), "exclude": (0.9, 0.3, 0.25, 0.55)}


def draw_spans():
    from ..operators import overrides
    context = bpy.context
    region = context.region
    ob = overrides.fused_armature(context) if context.scene is not None else None
    if region is None or ob is None:
        return
    spans = overrides.rule_spans(ob)
    if not spans:
        return
    import blf
    import gpu
    from gpu_extras.batch import batch_for_shader
    v2d = region.view2d
    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    gpu.state.blend_set('ALPHA')
    top = region.height - 2
    for k, (first, last, mode, label, outside) in enumerate(spans):
        x0 = v2d.view_to_region(first - 0.5, 0, clip=False)[0]
        x1 = v2d.view_to_region(last + 0.5, 0, clip=False)[0]
        y1 = top - k % 4 * (BAND_PX + 1)
        y0 = y1 - BAND_PX
        quad = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
        batch = batch_for_shader(shader, 'TRIS', {"pos": quad}, indices=((0, 1, 2), (0, 2, 3)))
        shader.uniform_float("color", (0.6, 0.6, 0.6, 0.4) if outside else COLOURS[mode])
        batch.draw(shader)
        blf.position(0, x0 + 2, y0 - 12, 0)
        blf.size(0, 11)
        blf.draw(0, label)
    gpu.state.blend_set('NONE')


def register():
    if not _handles:
        _handles.append(bpy.types.SpaceDopeSheetEditor.draw_handler_add(
            draw_spans, (), 'WINDOW', 'POST_PIXEL'))


def unregister():
    while _handles:
        bpy.types.SpaceDopeSheetEditor.draw_handler_remove(_handles.pop(), 'WINDOW')
