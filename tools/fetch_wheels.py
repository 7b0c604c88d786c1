"""Download the pinned OpenCV wheels the extension bundles into ./wheels (never committed).

The wheel list is the manifest's ``wheels``: for each Blender platform this runs
``pip download --only-binary=:all: --no-deps --python-version 3.11 --platform TAG`` and checks
that the file pip saved is exactly the one the manifest names. Wheels already present are
skipped, so re-running is free.

    python tools/fetch_wheels.py            # all four platforms (what `make extension` needs)
    python tools/fetch_wheels.py --only linux-x64

SKELETON_FUSION_WHEELS=linux-x64 (comma separated) does the same as --only.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    tomllib = None

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "opencv-python-headless==4.11.0.86"
# Blender platform -> the pip platform tag that selects its wheel.
PIP_PLATFORM = {
    "linux-x64": "manylinux2014_x86_64",
    "windows-x64": "win_amd64",
    "macos-x64": "macosx_13_0_x86_64",
    "macos-arm64": "macosx_13_0_arm64",
}


def manifest_wheels() -> dict:
    """Blender platform -> wheel file name, from blender_manifest.toml."""
    text = (ROOT / "blender_manifest.toml").read_text(encoding="utf-8")
    if tomllib is not None:
        wheels = tomllib.loads(text)["wheels"]
    else:  # minimal fallback: the wheel lines are plain quoted strings
        wheels = [ln.strip().strip('",') for ln in text.splitlines()
                  if ln.strip().startswith('"./wheels/')]
    out = {}
    for w in wheels:
        name = pathlib.PurePosixPath(w).name
        for plat, tag in PIP_PLATFORM.items():
            # the platform tag pip is asked for is the wheel's (last) platform tag
            if name.endswith(f"{tag}.whl"):
                out[plat] = name
    missing = set(PIP_PLATFORM) - set(out)
    if missing:
        raise SystemExit(f"blender_manifest.toml names no wheel for {sorted(missing)}")
    return out


def fetch(platforms, dest: pathlib.Path) -> int:
    wheels = manifest_wheels()
    dest.mkdir(parents=True, exist_ok=True)
    for plat in platforms:
        want = wheels[plat]
        if (dest / want).is_file() and (dest / want).stat().st_size > 0:
            print(f"wheels: {want} already present")
            continue
        print(f"wheels: downloading {PACKAGE} for {plat}", flush=True)
        # Download outside the package (Blender's builder packs every file in wheels/),
        # then move in under a .part name (excluded by the manifest) and rename: a build
        # running meanwhile never sees a partial wheel.
        with tempfile.TemporaryDirectory(prefix="skeleton_fusion_wheels_") as tmp:
            cmd = [sys.executable, "-m", "pip", "download", "-q", "--disable-pip-version-check",
                   "--only-binary=:all:", "--no-deps", "--python-version", "3.11",
                   "--platform", PIP_PLATFORM[plat], PACKAGE, "-d", tmp]
            r = subprocess.run(cmd)
            if r.returncode:
                print(f"wheels: pip download failed for {plat} (exit {r.returncode})",
                      file=sys.stderr)
                return 1
            got = sorted(p.name for p in pathlib.Path(tmp).glob("*.whl"))
            if got != [want]:
                print(f"wheels: pip saved {got} for {plat}, but blender_manifest.toml names "
                      f"{want}; update the manifest", file=sys.stderr)
                return 1
            part = dest / (want + ".part")
            shutil.move(str(pathlib.Path(tmp) / want), str(part))
            os.replace(part, dest / want)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default=os.environ.get("SKELETON_FUSION_WHEELS", ""),
                   help="comma-separated Blender platforms (default: all four)")
    p.add_argument("--dest", default=str(ROOT / "wheels"))
    a = p.parse_args(argv)
    plats = [s.strip() for s in a.only.split(",") if s.strip()] or list(PIP_PLATFORM)
    bad = [s for s in plats if s not in PIP_PLATFORM]
    if bad:
        p.error(f"unknown platform(s) {bad}; choose from {list(PIP_PLATFORM)}")
    return fetch(plats, pathlib.Path(a.dest))


if __name__ == "__main__":
    sys.exit(main())
