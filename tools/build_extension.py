"""Build and validate the extension zips with Blender's own extension builder.

    python tools/build_extension.py [--output-dir dist] [--universal]

By default one zip per platform (Blender's ``--split-platforms``): each holds the add-on and
only its own platform's OpenCV wheel (about 40-55 MB instead of 180 MB for all four), named
``skeleton_fusion-<version>-<platform>.zip`` (linux_x64, windows_x64, macos_x64,
macos_arm64). ``--universal`` builds the single zip with every wheel instead.

Uses ``blender --command extension build/validate`` when BLENDER_BIN names a Blender
binary, else the ``blender_ext.py`` that ships inside the installed ``bpy`` package
(``bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py``), run with this Python.
Prints the path of every zip it made (one line each, last on stdout).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent

# (platform.system(), platform.machine()) -> Blender's platform name
_PLATFORMS = {("Linux", "x86_64"): "linux-x64", ("Linux", "amd64"): "linux-x64",
              ("Windows", "AMD64"): "windows-x64", ("Windows", "x86_64"): "windows-x64",
              ("Darwin", "x86_64"): "macos-x64", ("Darwin", "arm64"): "macos-arm64"}


def current_platform() -> str:
    """Blender's name for this machine's platform (the zip to install here)."""
    import platform
    key = (platform.system(), platform.machine())
    if key not in _PLATFORMS:
        raise SystemExit(f"build_extension: no package for {key[0]} {key[1]}; the extension "
                         f"ships for {sorted(set(_PLATFORMS.values()))}")
    return _PLATFORMS[key]


def zip_platform(path) -> "str | None":
    """The Blender platform a split zip was built for (from its name), None if universal."""
    stem = pathlib.Path(path).stem
    for plat in set(_PLATFORMS.values()):
        if stem.endswith("-" + plat.replace("-", "_")):
            return plat
    return None


def for_platform(zips, platform=None) -> pathlib.Path:
    """The zip of ``zips`` to install on ``platform`` (this machine's by default): its own
    split zip, else the universal one."""
    platform = platform or current_platform()
    zips = [pathlib.Path(z) for z in zips]
    own = [z for z in zips if zip_platform(z) == platform]
    universal = [z for z in zips if zip_platform(z) is None]
    if own or universal:
        return (own or universal)[0]
    raise SystemExit(f"build_extension: none of {[z.name for z in zips]} is for {platform}")


def find_blender_ext() -> pathlib.Path:
    """blender_ext.py of the bpy package importable here (without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("build_extension: no bpy package here and BLENDER_BIN not set; "
                         "run it with .venv/4.5/bin/python or set BLENDER_BIN")
    for base in spec.submodule_search_locations:
        hits = sorted(pathlib.Path(base).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if hits:
            return hits[-1]
    raise SystemExit(f"build_extension: blender_ext.py not found in {spec.submodule_search_locations}")


def _command():
    blender = os.environ.get("BLENDER_BIN")
    if blender:
        return [blender, "--factory-startup", "--command", "extension"]
    return [sys.executable, str(find_blender_ext())]


def _check_wheels_folder(source_dir: pathlib.Path) -> None:
    """Blender's builder packs every file under wheels/, listed in the manifest or not: refuse
    strays (an old version's wheel would silently add ~50 MB) and missing wheels."""
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import fetch_wheels
    finally:
        sys.path.pop(0)
    want = set(fetch_wheels.manifest_wheels().values())
    folder = source_dir / "wheels"
    have = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
    have = {n for n in have if not n.endswith(".part")}
    if want - have:
        raise SystemExit(f"build_extension: missing wheels {sorted(want - have)}; run "
                         f"`make wheels` (tools/fetch_wheels.py)")
    if have - want:
        raise SystemExit(f"build_extension: {folder} holds files the manifest does not name: "
                         f"{sorted(have - want)}; delete them (they would be packaged)")


def _manifest_id_version(source_dir) -> str:
    import tomllib
    m = tomllib.loads((pathlib.Path(source_dir) / "blender_manifest.toml").read_text("utf-8"))
    return f"{m['id']}-{m['version']}"


def build(source_dir=ROOT, output_dir=ROOT / "dist", split_platforms=True) -> list:
    """Build (and validate) the packages, one per platform unless ``split_platforms`` is
    False; returns the zip paths."""
    source_dir = pathlib.Path(source_dir).resolve()
    output_dir = pathlib.Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    _check_wheels_folder(source_dir)
    cmd = _command()
    # Validate the sources first: a bad manifest fails here with Blender's own message.
    subprocess.run([*cmd, "validate", str(source_dir)], check=True)
    # An older build of this version in the other layout (universal vs split) would sit
    # beside the new zips and could be picked by mistake: remove it.
    ident = _manifest_id_version(source_dir)
    for old in output_dir.glob(f"{ident}*.zip"):
        if old.stem == ident or zip_platform(old) is not None:
            old.unlink()
    before = {p: p.stat().st_mtime_ns for p in output_dir.glob("*.zip")}
    args = [*cmd, "build", "--source-dir", str(source_dir), "--output-dir", str(output_dir)]
    if split_platforms:
        args.append("--split-platforms")
    subprocess.run(args, check=True)
    made = sorted(p for p in output_dir.glob("*.zip")
                  if before.get(p) != p.stat().st_mtime_ns)
    if not made:
        raise SystemExit(f"build_extension: the builder wrote no zip into {output_dir}")
    for z in made:  # and the built archive, as Blender's installer will read it
        subprocess.run([*cmd, "validate", str(z)], check=True)
    return made


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--output-dir", default=str(ROOT / "dist"))
    p.add_argument("--universal", action="store_true",
                   help="one zip with every platform's wheel instead of one zip per platform")
    a = p.parse_args(argv)
    try:
        made = build(ROOT, a.output_dir, split_platforms=not a.universal)
    except subprocess.CalledProcessError as e:
        print(f"build_extension: {' '.join(map(str, e.cmd[-3:]))} failed (exit {e.returncode})",
              file=sys.stderr)
        return 1
    for z in made:
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
