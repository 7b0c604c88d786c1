"""Blender tests: build the extension zip once per session with Blender's own builder,
install it into an isolated user folder with Blender's installer and run the scenarios of
``scenarios.py`` in one subprocess (bpy can be imported only once per process, and an
install changes global state). Each test then checks one scenario's result."""
import importlib.util
import json
import os
import pathlib
import subprocess
import sys

import pytest

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import build_extension  # noqa: E402
import fetch_wheels  # noqa: E402
sys.path.pop(0)


def _have_bpy() -> bool:
    return importlib.util.find_spec("bpy") is not None


@pytest.fixture(scope="session")
def extension_zips(tmp_path_factory):
    """The per-platform extension zips, built from this checkout into a fresh folder."""
    if not _have_bpy():
        pytest.skip(f"no bpy module for {sys.executable}; use .venv/<version>/bin/python")
    if fetch_wheels.fetch(list(fetch_wheels.PIP_PLATFORM), ROOT / "wheels"):
        pytest.fail("could not fetch the OpenCV wheels the manifest names")
    out = tmp_path_factory.mktemp("dist")
    try:
        made = build_extension.build(ROOT, out)
    except SystemExit as e:  # the builder's own one-line reason
        pytest.fail(str(e))
    return made


@pytest.fixture(scope="session")
def extension_zip(extension_zips):
    """This machine's platform zip (what a user here installs)."""
    return build_extension.for_platform(extension_zips)


@pytest.fixture(scope="session")
def blender_results(extension_zip, tmp_path_factory):
    """name -> result dict of every scenario, from one installed Blender session."""
    work = tmp_path_factory.mktemp("blender")
    out = work / "results.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER_")}
    before = _user_config_snapshot()
    proc = subprocess.run(
        [sys.executable, str(HERE / "scenarios.py"), "--zip", str(extension_zip),
         "--work", str(work), "--json", str(out)],
        cwd=str(work), env=env, capture_output=True, text=True, timeout=600)
    if not out.exists():
        pytest.fail(f"the scenario run crashed (exit {proc.returncode}):\n"
                    f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    results = {r["name"]: r for r in json.loads(out.read_text())}
    results["_log"] = proc.stdout + proc.stderr
    results["_user_config"] = (before, _user_config_snapshot())
    return results


def _user_config_snapshot() -> dict:
    """Every file under the developer's own Blender config folder, with its mtime."""
    base = pathlib.Path(os.environ.get("XDG_CONFIG_HOME", pathlib.Path.home() / ".config")) / "blender"
    if not base.is_dir():
        return {}
    return {str(p): p.stat().st_mtime_ns for p in base.rglob("*") if p.is_file()}
