#!/usr/bin/env python3
"""Write docker/requirements.lock from docker/constraints.txt, with the hashes PyPI publishes.

    python3 docker/lock.py            # rewrite docker/requirements.lock
    python3 docker/lock.py --check    # exit 1 if the lock file is not what it would write

For every `name==version` line of constraints.txt it asks the PyPI JSON API for that
release's files and keeps the SHA-256 of each one pip could pick in the image: wheels for
CPython 3.11 (cp311, abi3, py3) on manylinux x86_64 up to glibc 2.36 (Debian bookworm)
and pure-Python wheels; the sdist only where there is no such wheel.
The Dockerfile installs the result with `pip install --require-hashes --no-deps`, so
constraints.txt must name every package the project needs, dependencies included.
Standard library only.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONSTRAINTS = HERE / "constraints.txt"
LOCK = HERE / "requirements.lock"
INDEX = "https://pypi.org/pypi"
PY_MINOR = 11  # CPython 3.11, as the base image
GLIBC = (2, 36)  # Debian bookworm
# x86_64 only: moderngl 5.13.0 has no manylinux aarch64 wheel, and its sdist would need a
# compiler and GL headers in the image (and pip does not hash-check build dependencies).
ARCHES = ("x86_64",)

HEADER = """\
# Hash-pinned dependencies of the image: `pip install --require-hashes --no-deps -r` this.
# Generated from docker/constraints.txt by docker/lock.py (same versions) with the SHA-256
# that PyPI publishes for each file pip can pick on CPython 3.11, manylinux x86_64.
# Do not edit by hand. To regenerate: edit docker/constraints.txt, then run
#     python3 docker/lock.py
"""


def python_ok(py: str, abi: str) -> bool:
    if py in ("py3", f"py3{PY_MINOR}") and abi == "none":
        return True
    if py == f"cp3{PY_MINOR}" and abi in (f"cp3{PY_MINOR}", "none"):
        return True
    m = re.fullmatch(r"cp3(\d+)", py)
    return bool(m) and abi == "abi3" and int(m.group(1)) <= PY_MINOR


def platform_ok(plat: str, arch: str) -> bool:
    if plat == "any":
        return True
    legacy = {"manylinux2014"} | ({"manylinux1", "manylinux2010"} if arch == "x86_64" else set())
    if plat in {f"{tag}_{arch}" for tag in legacy}:
        return True
    m = re.fullmatch(rf"manylinux_(\d+)_(\d+)_{arch}", plat)
    return bool(m) and (int(m.group(1)), int(m.group(2))) <= GLIBC


def wheel_fits(filename: str, arch: str) -> bool:
    """True if pip on CPython 3.11 / manylinux `arch` would accept this wheel."""
    parts = filename[: -len(".whl")].split("-")
    pys, abis, plats = (p.split(".") for p in parts[-3:])
    return any(python_ok(p, a) for p in pys for a in abis) and any(
        platform_ok(p, arch) for p in plats
    )


def read_constraints(path: Path) -> list[tuple[str, str]]:
    pins = []
    for raw in path.read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if not m:
            sys.exit(f"{path.name}: not a `name==version` pin: {raw!r}")
        pins.append((m.group(1), m.group(2)))
    return pins


def release_files(name: str, version: str) -> list[dict]:
    with urllib.request.urlopen(f"{INDEX}/{name}/json", timeout=120) as resp:
        releases = json.load(resp)["releases"]
    if version not in releases:
        sys.exit(f"{name}=={version}: no such release on PyPI")
    return releases[version]


def lock_entry(name: str, version: str) -> str:
    files = release_files(name, version)
    chosen: dict[str, str] = {}  # filename -> sha256
    for arch in ARCHES:
        wheels = [
            f for f in files if f["filename"].endswith(".whl") and wheel_fits(f["filename"], arch)
        ]
        if not wheels:
            wheels = [f for f in files if f["packagetype"] == "sdist"]
            print(f"{name}=={version}: no wheel for {arch}, locking the sdist", file=sys.stderr)
        if not wheels:
            sys.exit(f"{name}=={version}: nothing installable for {arch}")
        chosen.update((f["filename"], f["digests"]["sha256"]) for f in wheels)
    for f in files:
        if f["filename"] in chosen and f.get("yanked"):
            print(f"{name}=={version}: {f['filename']} is yanked", file=sys.stderr)
    hashes = sorted(set(chosen.values()))
    return " \\\n".join([f"{name}=={version}", *(f"    --hash=sha256:{h}" for h in hashes)])


def render() -> str:
    pins = sorted(read_constraints(CONSTRAINTS), key=lambda p: p[0].lower().replace("_", "-"))
    return HEADER + "".join(lock_entry(n, v) + "\n" for n, v in pins)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument(
        "--check",
        action="store_true",
        help="do not write; exit 1 if requirements.lock is out of date",
    )
    args = ap.parse_args()
    text = render()
    if args.check:
        if not LOCK.exists() or LOCK.read_text() != text:
            print(f"{LOCK.name} is out of date: run python3 docker/lock.py", file=sys.stderr)
            return 1
        return 0
    LOCK.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
