"""Core tests run the engine without Blender: bpy must never be imported here."""
import sys

import pytest


@pytest.fixture(autouse=True)
def _no_blender():
    yield
    assert "bpy" not in sys.modules, "the engine imported bpy"
    assert "mathutils" not in sys.modules, "the engine imported mathutils"
