"""The extension through Blender's real build + install path (see conftest.py)."""
import importlib.util
import pathlib
import zipfile

import pytest

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
_spec = importlib.util.spec_from_file_location("sf_scenarios", HERE / "scenarios.py")
scenarios = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenarios)  # no bpy import at module level


def test_zip_contents(extension_zips):
    """One zip per platform: each has the add-on, the licence and its own platform's OpenCV
    wheel only (and a manifest narrowed to that platform), nothing else."""
    import build_extension
    import fetch_wheels
    wheels = fetch_wheels.manifest_wheels()
    plats = {build_extension.zip_platform(z): z for z in extension_zips}
    assert set(plats) == set(wheels), sorted(z.name for z in extension_zips)
    for plat, z in plats.items():
        names = zipfile.ZipFile(z).namelist()
        top = {n.split("/")[0] for n in names}
        assert top == {"__init__.py", "blender_manifest.toml", "LICENSE", "fusion", "operators",
                       "ui", "wheels"} | ({"README.md"} & top), (z.name, sorted(top))
        assert sorted(n for n in names if n.startswith("wheels/")) == [f"wheels/{wheels[plat]}"]
        assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
        assert z.name == f"skeleton_fusion-0.1.0-{plat.replace('-', '_')}.zip"
        man = zipfile.ZipFile(z).read("blender_manifest.toml").decode()
        assert f'platforms = ["{plat}"]' in man, man[-400:]
        # the OpenCV wheel is most of it: the whole zip is at most 2 MB more than the wheel
        assert z.stat().st_size < (ROOT / "wheels" / wheels[plat]).stat().st_size + 2_000_000
    assert build_extension.for_platform(extension_zips, "linux-x64") == plats["linux-x64"]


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
