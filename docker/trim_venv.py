#!/usr/bin/env python3
"""Trim a virtual environment to what running the rig needs (the image's build stage).

    python3 docker/trim_venv.py [--strip] /opt/venv

It removes:

- the packages' own test suites (`tests` directories inside site-packages);
- what the collision library's cmeel wheels carry for building against them: headers,
  static libraries, CMake and pkg-config files, command-line tools, documentation;
- the copies of a shared library that a wheel holds once per name (libX.so, libX.so.N,
  libX.so.N.M: wheels cannot hold symbolic links): each becomes a link to the one with the
  longest name, in the same directory;
- with --strip, the symbols and debug information of the cmeel wheels' libraries and of
  any other library built with debug information (`strip --strip-unneeded`, binutils):
  what a debugger would read, never what the dynamic linker needs. Each one must still
  load afterwards, else it is put back; the libraries that auditwheel vendored are
  left alone (see `strippable`).

Prints what it removed and how much. Standard library only.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

# Under a cmeel prefix: for building against its libraries, never for running them.
CMEEL_BUILD_ONLY = (
    "include",
    "share",
    "bin",
    "lib/cmake",
    "lib/pkgconfig",
    "lib64/cmake",
    "lib64/pkgconfig",
)


def size_of(path: Path) -> int:
    if path.is_symlink() or path.is_file():
        return path.lstat().st_size
    return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() or p.is_symlink())


def remove(path: Path) -> int:
    freed = size_of(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()
    return freed


def site_packages(venv: Path) -> list[Path]:
    return sorted(venv.glob("lib/python3*/site-packages"))


def test_suites(site: Path) -> list[Path]:
    """`tests` directories of packages (a directory with an __init__.py above them)."""
    found = []
    for path in sorted(site.rglob("tests")):
        in_package = path.is_dir() and (path.parent / "__init__.py").exists()
        if in_package and not any(parent in found for parent in path.parents):
            found.append(path)
    return found


def cmeel_build_files(site: Path) -> list[Path]:
    prefix = site / "cmeel.prefix"
    if not prefix.is_dir():
        return []
    found = [prefix / sub for sub in CMEEL_BUILD_ONLY if (prefix / sub).exists()]
    found += sorted(p for lib in ("lib", "lib64") for p in (prefix / lib).glob("*.a"))
    return found


def link_duplicate_libraries(root: Path) -> int:
    """Identical `lib*.so*` files of one directory become links to the longest-named one."""
    groups: dict[tuple[Path, str], list[Path]] = defaultdict(list)
    for path in root.rglob("lib*.so*"):
        if path.is_file() and not path.is_symlink():
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            groups[(path.parent, digest)].append(path)
    freed = 0
    for paths in groups.values():
        if len(paths) < 2:
            continue
        keep = max(paths, key=lambda p: (len(p.name), p.name))
        for path in paths:
            if path != keep:
                freed += path.stat().st_size
                path.unlink()
                os.symlink(keep.name, path)
    return freed


def strippable(path: Path, site: Path) -> bool:
    """A library worth stripping: the cmeel wheels' and any with debug information, never
    one that auditwheel vendored (`*.libs/`): those were rewritten by patchelf, and
    stripping them leaves them unloadable ("ELF load command address/offset not
    page-aligned")."""
    if path.is_symlink() or not path.is_file() or any(p.suffix == ".libs" for p in path.parents):
        return False
    with path.open("rb") as f:
        if f.read(4) != b"\x7fELF":
            return False
    if (site / "cmeel.prefix") in path.parents:
        return True
    sections = subprocess.run(
        ["readelf", "--section-headers", "--wide", str(path)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return ".debug_info" in sections


def loads(path: Path) -> bool:
    """Whether the dynamic linker loads the library (in a process of its own)."""
    probe = "import ctypes, sys; ctypes.CDLL(sys.argv[1])"
    run = subprocess.run([sys.executable, "-c", probe, str(path)], capture_output=True)
    return run.returncode == 0


def strip_libraries(site: Path) -> int:
    """`strip --strip-unneeded` the strippable shared objects under site that load, each
    kept only if it still loads afterwards (else the original is put back); those that
    do not load here to begin with (a system library they need is absent, and nothing
    of the rig uses them) are left as they are. The bytes freed."""
    freed = 0
    for path in sorted(site.rglob("*.so*")):
        if not strippable(path, site) or not loads(path):
            continue
        original = path.with_name(path.name + ".unstripped")
        shutil.copy2(path, original)
        subprocess.run(["strip", "--strip-unneeded", str(path)], check=True)
        if loads(path):
            freed += original.stat().st_size - path.stat().st_size
            original.unlink()
        else:
            print(f"trim_venv: {path.relative_to(site)} does not load stripped: kept as it was")
            original.replace(path)
    return freed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("venv", type=Path, help="the virtual environment to trim in place")
    parser.add_argument(
        "--strip", action="store_true", help="also strip the libraries (needs binutils)"
    )
    args = parser.parse_args()
    sites = site_packages(args.venv)
    if not sites:
        print(f"trim_venv: no site-packages under {args.venv}", file=sys.stderr)
        return 1
    total = 0
    for site in sites:
        for path in test_suites(site) + cmeel_build_files(site):
            freed = remove(path)
            total += freed
            print(f"trim_venv: removed {path.relative_to(site)} ({freed / 1e6:.1f} MB)")
        freed = link_duplicate_libraries(site)
        total += freed
        print(f"trim_venv: linked duplicate shared libraries ({freed / 1e6:.1f} MB)")
        if args.strip:
            freed = strip_libraries(site)
            total += freed
            print(f"trim_venv: stripped the shared libraries ({freed / 1e6:.1f} MB)")
    print(f"trim_venv: {total / 1e6:.0f} MB freed in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
