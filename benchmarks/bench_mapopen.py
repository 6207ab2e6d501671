"""Cost of reading a map into memory instead of memory-mapping it.

``MapFile.open`` copies the file into process memory (no SIGBUS when the file is
truncated, no change under the validated views). This compares it with the
memory-mapped open it replaced, each in a fresh subprocess: median open-and-validate
time over repeated opens, and resident memory after one open.

    python benchmarks/bench_mapopen.py map.slmap
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

_CASE = """
import json, mmap, statistics, sys, time
from splatloc_rt.mapfile import MapFile
from splatloc_rt.memory import resident_bytes
path, how = sys.argv[1], sys.argv[2]

def load():
    if how == "read":
        return MapFile.open(path)
    with open(path, "rb") as f:
        return MapFile(mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ))

rss0 = resident_bytes()
keep = load()
rss1 = resident_bytes()
times = []
for _ in range(20):
    t = time.perf_counter()
    load().close()
    times.append(1e3 * (time.perf_counter() - t))
mb = (rss1 - rss0) / 2**20
print(json.dumps({"open_ms": statistics.median(times), "rss_mb": mb}))
"""


def measure(path: str, how: str) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, "-c", _CASE, path, how],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map", help="a .slmap file")
    args = parser.parse_args(argv)
    for how in ("mmap", "read"):
        r = measure(args.map, how)
        print(
            f"{how:>5}: open+validate {r['open_ms']:.1f} ms (median of 20), "
            f"resident +{r['rss_mb']:.1f} MB"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
