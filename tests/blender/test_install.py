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


def test_developer_blender_config_untouched(blender_results):
    """The whole install + scenario run wrote nothing into ~/.config/blender."""
    before, after = blender_results["_user_config"]
    assert after == before


@pytest.mark.parametrize("name", list(scenarios.SCENARIOS))
def test_scenario(blender_results, name):
    _check(blender_results, name)


def test_manifest_matches_the_wheel_fetcher():
    """The manifest's metadata and wheels, and the four platforms fetch_wheels downloads."""
    import tomllib

    import fetch_wheels
    m = tomllib.loads((HERE.parent.parent / "blender_manifest.toml").read_text())
    assert (m["id"], m["name"], m["version"], m["type"]) == \
        ("skeleton_fusion", "Skeleton Fusion", "0.1.0", "add-on")
    assert m["blender_version_min"] == "4.2.0" and m["license"] == ["SPDX:GPL-3.0-or-later"]
    assert m["permissions"]["files"]
    plats = {"linux-x64", "windows-x64", "macos-x64", "macos-arm64"}
    assert set(m["platforms"]) == plats
    wheels = fetch_wheels.manifest_wheels()
    assert set(wheels) == plats
    assert sorted(f"./wheels/{n}" for n in wheels.values()) == sorted(m["wheels"])
    assert all(n.startswith("opencv_python_headless-4.11.0.86-cp37-abi3-") for n in wheels.values())
    excluded = set(m["build"]["paths_exclude_pattern"])
    assert {"/tests/", "/docs/", "/bench/", "/tools/", "/.venv/", "/dist/", "__pycache__/"} <= excluded
