import pytest

from shared.errors import ConfigError
from shared.topics import Topics, id_from_key, parse_alive_key


def test_every_key_is_built_from_the_site() -> None:
    t = Topics("lab")
    assert t.lidar_packets("vlp16") == "arcas/lab/lidar/vlp16/packets"
    assert t.lidar_cloud("vlp16") == "arcas/lab/lidar/vlp16/cloud"
    assert t.detections("vlp16") == "arcas/lab/detections/vlp16"
    assert t.tracks() == "arcas/lab/tracks"
    assert t.headset_pose("hs1") == "arcas/lab/headsets/hs1/pose"
    assert t.headset_transform("hs1") == "arcas/lab/headsets/hs1/transform"
    assert t.group_pose("g", "hs1") == "arcas/lab/groups/g/poses/hs1"
    assert t.group_transform("g", "hs1") == "arcas/lab/groups/g/transforms/hs1"
    assert t.alive("tracker", "0") == "arcas/lab/alive/tracker/0"
    assert t.status("tracker", "0") == "arcas/lab/status/tracker/0"


def test_default_site_is_demo() -> None:
    assert Topics().tracks() == "arcas/demo/tracks"


def test_wildcards_build_subscription_patterns() -> None:
    assert Topics().lidar_cloud("*") == "arcas/demo/lidar/*/cloud"
    assert Topics().alive("*", "*") == "arcas/demo/alive/*/*"


@pytest.mark.parametrize("bad", ["a/b", "", "x*", "$y", "with space", "q?"])
def test_ids_that_would_break_a_key_are_refused(bad: str) -> None:
    with pytest.raises(ConfigError, match="cannot be used in a Zenoh key"):
        Topics(bad)
    with pytest.raises(ConfigError):
        Topics().lidar_cloud(bad)


def test_alive_keys_parse_back() -> None:
    assert parse_alive_key(Topics("s").alive("detector", "box-2")) == ("s", "detector", "box-2")
    with pytest.raises(ValueError):
        parse_alive_key("arcas/s/tracks")
    assert id_from_key(Topics().lidar_cloud("left"), "lidar") == "left"
