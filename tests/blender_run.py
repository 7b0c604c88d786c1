"""Run the Blender test scenarios (tests/blender/scenarios.py) inside a real Blender binary:

    blender -b --factory-startup --python-exit-code 1 --python tests/blender_run.py [-- NAME ...]

The exit status is 1 when any scenario fails. Blender reads its user folders when it starts,
so the first run only creates an isolated user folder in a temporary directory and starts
the same command again with every BLENDER_USER_* variable pointing there; the developer's own
Blender configuration is never touched. That second Blender builds the extension with
``blender --command extension build`` (its own builder), installs it with its own installer,
and runs the scenarios. Also works as ``.venv/4.5/bin/python tests/blender_run.py`` (the
bpy module: the zip is built with the bpy package's blender_ext.py and the scenarios run in
a subprocess, exactly as the pytest suite does).
"""
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
IN_BLENDER = "bpy" in sys.modules   # a Blender binary imports bpy before running scripts

sys.path[:0] = [str(HERE / "blender"), str(ROOT / "tools")]
import build_extension  # noqa: E402
import fetch_wheels  # noqa: E402
import scenarios  # noqa: E402


def _names() -> list:
    argv = sys.argv
    return argv[argv.index("--") + 1:] if "--" in argv else []


def _fetch_wheels():
    if fetch_wheels.fetch(list(fetch_wheels.PIP_PLATFORM), ROOT / "wheels"):
        raise SystemExit("blender_run: could not fetch the wheels (run `make wheels`)")


def _binary() -> str:
    """This Blender (BLENDER_BIN, when set, names it: e.g. a wrapper script)."""
    import bpy
    return os.environ.get("BLENDER_BIN") or bpy.app.binary_path


def _relaunch_isolated(names) -> int:
    """Start this same script in a new Blender whose user folders are all temporary."""
    import bpy
    work = pathlib.Path(tempfile.mkdtemp(prefix="skeleton_fusion_blender_"))
    try:
        env = dict(os.environ)
        env.update({f"BLENDER_USER_{k}": str(work / "user" / k.lower())
                    for k in scenarios.USER_DIRS})
        env["SKELETON_FUSION_ISOLATED"] = "1"
        env["SKELETON_FUSION_WORK"] = str(work)
        cmd = [_binary(), "-b", "--factory-startup", "--python-exit-code", "1",
               "--python", str(pathlib.Path(__file__).resolve()), "--", *names]
        return subprocess.run(cmd, env=env).returncode
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run_here(names) -> int:
    """In the isolated Blender: build with this binary, install, run the scenarios."""
    import bpy
    work = pathlib.Path(os.environ["SKELETON_FUSION_WORK"])
    os.environ["BLENDER_BIN"] = _binary()
    _fetch_wheels()
    zip_path = build_extension.for_platform(build_extension.build(ROOT, work / "dist"))
    print(f"== Blender {bpy.app.version_string}: scenarios on {zip_path.name}", flush=True)
    results = scenarios.run(zip_path, work / "scratch", names or None)
    return 0 if scenarios.report(results) else 1


def _run_bpy_module(names) -> int:
    _fetch_wheels()
    with tempfile.TemporaryDirectory(prefix="skeleton_fusion_bpy_") as tmp:
        zip_path = build_extension.for_platform(
            build_extension.build(ROOT, pathlib.Path(tmp) / "dist"))
        env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER_")}
        return subprocess.run([sys.executable, str(HERE / "blender" / "scenarios.py"),
                               "--zip", str(zip_path), "--work", tmp, *names],
                              env=env).returncode


def main() -> int:
    names = _names()
    unknown = [n for n in names if n not in scenarios.SCENARIOS]
    if unknown:
        print(f"blender_run: unknown scenarios {unknown}; known: {list(scenarios.SCENARIOS)}",
              file=sys.stderr)
        return 2
    if not IN_BLENDER:
        return _run_bpy_module(names)
    if os.environ.get("SKELETON_FUSION_ISOLATED") != "1":
        return _relaunch_isolated(names)
    return _run_here(names)


if __name__ == "__main__":
    rc = main()
    if not IN_BLENDER:
        sys.exit(rc)
    # Inside Blender an uncaught exception is what --python-exit-code turns into exit status
    # 1; success simply returns, so Blender shuts down normally.
    if rc:
        raise RuntimeError(f"Blender scenarios failed (status {rc})")
