"""The extension through Blender's real build + install path (see conftest.py)."""
import importlib.util
import pathlib
import zipfile

import pytest

HERE = pathlib.Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("sf_scenarios", HERE / "scenarios.py")
scenarios = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenarios)  # no bpy import at module level


def test_zip_contents(extension_zip):
    """The package has the add-on, the licence and all four wheels, and nothing else."""
    import build_extension  # noqa: F401  (conftest put tools/ on the path at import)
    names = zipfile.ZipFile(extension_zip).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"__init__.py", "blender_manifest.toml", "LICENSE", "fusion", "operators",
                   "ui", "wheels"} | ({"README.md"} & top), sorted(top)
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    assert len(wheels) == 4 and all("opencv_python_headless-4.11.0.86" in w for w in wheels)
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    assert extension_zip.name == "skeleton_fusion-0.1.0.zip"


def _check(blender_results, name):
    assert blender_results["install"]["status"] == "pass", blender_results["install"]["message"]
    r = blender_results.get(name)
    assert r is not None, f"scenario {name} did not run:\n{blender_results['_log'][-3000:]}"
    if r["status"] == "skip":
        pytest.skip(r["message"])
    assert r["status"] == "pass", r["message"]


@pytest.mark.parametrize("name", list(scenarios.SCENARIOS))
def test_scenario(blender_results, name):
    _check(blender_results, name)
