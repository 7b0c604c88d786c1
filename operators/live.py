"""Live Re-fuse: when a take's Live Re-fuse is on, a change of sigma, rho, a tolerance (any
fusion parameter), Lean Keys or the markers re-fuses and re-bakes by itself, once the edits
pause for :data:`DELAY_S` (dragging a slider sends many updates; a Re-fuse from the cached
evidence takes ~0.1 s, so one per pause keeps the UI responsive).

Only from the cached evidence: a parameter that needs the images (or a cache lost on reload)
waits for the Re-fuse button, and the panel's "Last Fuse" line says so. One timer function
for all takes (:func:`_tick`), removed on unregister. Each live Re-fuse pushes an undo step,
so undo steps back through them like through the button's.
"""
from __future__ import annotations

import sys
import time
import traceback

import bpy

from . import session

DELAY_S = 0.3
_due: dict = {}          # armature object name -> time.monotonic() deadline
_busy = False            # a Re-fuse writing the settings must not re-arm the timer


def changed(settings, context) -> None:
    """Property update callback of the take settings (ui/props.py)."""
    if _busy or not settings.is_take or not settings.live_refuse:
        return
    _due[settings.id_data.name] = time.monotonic() + DELAY_S
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=DELAY_S)


def pending() -> list:
    return sorted(_due)


def run(context, ob) -> str:
    """One live Re-fuse of ``ob``: 'refused', 'waits' (needs the button) or 'error'."""
    global _busy
    from ..fusion.errors import TakeError
    import json
    s = ob.skeleton_fusion
    try:
        params = session.params_from_settings(s)
    except TakeError as e:
        s.last_fuse = f"live Re-fuse: {e}"
        return "error"
    paths = json.loads(s.source or "[]")
    entry = session.CACHE.get(session.fusion_hash(paths, params)) or session.latest(paths)
    why = session._needs_files(entry, params)
    if why:
        s.last_fuse = f"live Re-fuse waits for the Re-fuse button: {why}"
        return "waits"
    _busy = True
    try:
        session.refuse_armature(context, ob)
        s.last_fuse = "live " + s.last_fuse
    except Exception as e:            # never a traceback out of a timer
        traceback.print_exc(file=sys.stderr)
        s.last_fuse = f"live Re-fuse failed: {type(e).__name__}: {e}"
        return "error"
    finally:
        _busy = False
    try:
        bpy.ops.ed.undo_push(message="Live Re-fuse")
    except RuntimeError:               # no window (background): nothing to push to
        pass
    return "refused"


def flush(context=None) -> dict:
    """Run every pending live Re-fuse now (what the timer does when its delay is over)."""
    context = context or bpy.context
    out = {}
    for name in list(_due):
        _due.pop(name, None)
        ob = bpy.data.objects.get(name)
        if ob is not None and ob.type == 'ARMATURE' and ob.skeleton_fusion.is_take:
            out[name] = run(context, ob)
    return out


def _tick():
    now = time.monotonic()
    ready = [n for n, t in _due.items() if t <= now]
    for name in ready:
        _due.pop(name, None)
        ob = bpy.data.objects.get(name)
        if ob is not None and ob.type == 'ARMATURE' and ob.skeleton_fusion.is_take:
            run(bpy.context, ob)
    if _due:
        return max(0.05, min(_due.values()) - time.monotonic())
    return None


def unregister() -> None:
    _due.clear()
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
