"""tgsformer_ros.dds: the shipped Fast DDS profile is applied only when the user chose none, and
the start-up checks name what loses large best-effort images (no rclpy needed)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from tgsformer_ros import dds


def test_profile_is_shipped_and_well_formed():
    path = dds.profile_path()
    assert path is not None and path.name == dds.PROFILE_NAME
    root = ET.parse(path).getroot()
    ns = {"d": "http://www.eprosima.com"}
    assert root.find(".//d:transport_descriptor/d:type", ns).text == "UDPv4"
    assert int(root.find(".//d:receiveBufferSize", ns).text) >= 4 * 2**20
    assert root.find(".//d:participant", ns).get("is_default_profile") == "true"
    assert root.find(".//d:useBuiltinTransports", ns).text == "false"


def test_apply_profile_respects_the_users_choice():
    env: dict[str, str] = {}
    note = dds.apply_profile(env)
    var = dds.profile_variable(env)
    assert env[var] == str(dds.profile_path()) and "applied" in note
    assert dds.transport_problems(env, rmem_max=16 * 2**20) == []
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    assert "the user's" in dds.apply_profile(mine) and mine == {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    empty = {"FASTDDS_DEFAULT_PROFILES_FILE": ""}  # an explicit "Fast DDS defaults"
    dds.apply_profile(empty)
    assert empty == {"FASTDDS_DEFAULT_PROFILES_FILE": ""}
    off = {"TGSFORMER_DDS_PROFILE": "off"}
    dds.apply_profile(off)
    assert set(off) == {"TGSFORMER_DDS_PROFILE"}
    cyclone = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert dds.apply_profile(cyclone) is None and dds.transport_problems(cyclone, rmem_max=0) == []


def test_transport_problems_say_what_to_do():
    problems = dds.transport_problems({}, rmem_max=212992)
    assert len(problems) == 2
    assert "no Fast DDS profile" in problems[0] and dds.PROFILE_NAME in problems[0]
    assert "212992" in problems[1] and "sysctl -w net.core.rmem_max=" in problems[1]
    missing = dds.transport_problems({"FASTRTPS_DEFAULT_PROFILES_FILE": "/nonexistent.xml"}, rmem_max=None)
    assert len(missing) == 1 and "does not exist" in missing[0]
