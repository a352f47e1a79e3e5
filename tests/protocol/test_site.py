"""The work site (`[site]`): one description the backend and the emulator both read."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.config import EmulatorConfig
from emulator.world import geometry as geo
from protocol.config import load_section
from protocol.site import SiteConfig, static_solids, tool_rest_pose

NO_ENV: dict[str, str] = {}


@pytest.fixture
def write(tmp_path):
    def write(text: str):
        path = tmp_path / "rig.toml"
        path.write_text(text, encoding="utf-8")
        return path

    return write


def test_the_emulators_world_is_built_from_the_site(write) -> None:
    path = write("[site]\nseabed_z_m = -2.0\n[site.bucket]\nposition_m = [1.3, -0.6, -1.2]\n")
    site = load_section("site", SiteConfig, path, NO_ENV)
    scene = load_section("emulator", EmulatorConfig, path, NO_ENV).scene
    assert site.seabed_z_m == scene.seabed_z_m == -2.0
    assert site.bucket == scene.bucket
    assert scene.bucket.position_m == [1.3, -0.6, -1.2]
    # The world's solids are the site's, as the backend sees them.
    backend_view = {s.name: s.pose for s in static_solids(site)}
    world = [*geo.rov_parts(scene), *geo.bucket_parts(scene.bucket), geo.seabed_part(scene)]
    assert sorted(backend_view) == sorted(p.name for p in world)
    for part in world:
        np.testing.assert_allclose(part.pose, backend_view[part.name])
    np.testing.assert_allclose(geo.initial_tool_pose(scene), tool_rest_pose(site))


def test_a_scene_key_moves_the_world_but_not_the_site(write) -> None:
    """[emulator.scene] may put the world elsewhere (a survey error): the site's other
    keys of the same table still come through."""
    path = write(
        "[site.bucket]\nposition_m = [1.3, -0.6, -1.2]\nrpy_deg = [0.0, -45.0, -20.0]\n"
        "[emulator.scene.bucket]\nposition_m = [1.35, -0.6, -1.2]\n"
    )
    site = load_section("site", SiteConfig, path, NO_ENV)
    scene = load_section("emulator", EmulatorConfig, path, NO_ENV).scene
    assert site.bucket.position_m == [1.3, -0.6, -1.2]
    assert scene.bucket.position_m == [1.35, -0.6, -1.2]
    assert scene.bucket.rpy_deg == site.bucket.rpy_deg == [0.0, -45.0, -20.0]


def test_an_environment_override_of_the_site_reaches_the_world(write) -> None:
    env = {"UW3HIL_SITE__SEABED_Z_M": "-1.9"}
    path = write("[site]\n")
    assert load_section("emulator", EmulatorConfig, path, env).scene.seabed_z_m == -1.9
    assert load_section("site", SiteConfig, path, env).seabed_z_m == -1.9


def test_without_a_site_section_both_have_the_defaults(write) -> None:
    path = write("[emulator]\n")
    assert load_section("site", SiteConfig, path, NO_ENV) == SiteConfig()
    scene = load_section("emulator", EmulatorConfig, path, NO_ENV).scene
    assert SiteConfig.model_validate(scene.model_dump(include=set(SiteConfig.model_fields))) == (
        SiteConfig()
    )


def test_the_site_solids_are_named_once_and_the_seabed_is_a_plane() -> None:
    solids = static_solids(SiteConfig())
    names = [s.name for s in solids]
    assert len(names) == len(set(names))
    seabed = next(s for s in solids if s.name == "seabed")
    assert seabed.shape == "plane" and seabed.pose[2, 3] == SiteConfig().seabed_z_m
    assert all(s.pose.shape == (4, 4) for s in solids)
