"""`make bench`: run every bench/bench_*.py (each prints its figures and writes
bench/results/<name>.json), then print one summary. Benchmarks are measurements, not tests:
a slow machine makes slow numbers, never a failure. A benchmark that crashes is a failure."""
import json
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent


def main(argv):
    only = set(argv)
    scripts = sorted(p for p in HERE.glob("bench_*.py") if not only or p.stem[6:] in only)
    (HERE / "results").mkdir(exist_ok=True)
    failed = []
    for s in scripts:
        print(f"\n===== {s.name}", flush=True)
        t = time.perf_counter()
        rc = subprocess.call([sys.executable, str(s)], cwd=ROOT)
        print(f"===== {s.name}: exit {rc} in {time.perf_counter() - t:.1f} s", flush=True)
        if rc:
            failed.append(s.name)
    print("\n===== summary")
    for f in sorted((HERE / "results").glob("*.json")):
        print(f"{f.stem}: {json.dumps(json.loads(f.read_text()), indent=None)[:2000]}")
    if failed:
        print("failed:", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
