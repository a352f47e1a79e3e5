"""The collision model's figures for `uw3hil bench --only collision`, in this process:
one full distance query, and the path check of a typical assisted motion, both against
the configured site's static solids (ROV frame, bucket, seabed) as the backend reads them."""

from __future__ import annotations

import sys

from backend.collision.bench import assisted_path, bench_min_distance, bench_path_check
from backend.config import BackendConfig
from protocol.config import load_section
from protocol.site import SiteConfig, static_solids

from ..scenes import DEFAULT_OBJECT


def _scene() -> list:
    return static_solids(load_section("site", SiteConfig))


def _goal():
    """Eq. 6 for the default object: backed off the approach offset along its approach."""
    goal = DEFAULT_OBJECT.copy()
    offset_m = load_section("backend", BackendConfig).assist.approach_offset_mm / 1000
    goal[:3, 3] -= offset_m * DEFAULT_OBJECT[:3, 0]
    return goal


def collision_figures() -> dict:
    print("bench: collision distance query, path check", file=sys.stderr, flush=True)
    obstacles = _scene()
    path = assisted_path(_goal())
    check_ms, verdict = bench_path_check(obstacles, path)
    return {
        "collision_min_distance_us_p50": round(bench_min_distance(obstacles), 1),
        "collision_path_check_ms_p50": round(check_ms, 2),
        "collision_path_s": round(path.duration_s, 2),
        "collision_path_postures": verdict.postures,
        "collision_path_ok": verdict.ok,
    }
