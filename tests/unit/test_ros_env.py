"""The DDS environment (delta_twin.ros.env): loopback-only DDS, the children's environment."""
from __future__ import annotations

import os
import sys

from delta_twin.ros.env import (BOOTSTRAP_FLAG, DISCOVERY_RANGE, LAN_OPT_IN, PROFILES_FILE,
                                confine_dds_to_loopback, node_env, profile_path)


def test_confine_dds_sets_both_variables_unless_opted_out():
    env = {}
    changes = confine_dds_to_loopback(env)
    assert env[DISCOVERY_RANGE] == "LOCALHOST" and env[PROFILES_FILE] == str(profile_path())
    assert profile_path().name == "fastdds_localhost.xml" and profile_path().is_file()
    assert set(changes) == {DISCOVERY_RANGE, PROFILES_FILE}
    assert confine_dds_to_loopback(env) == {}  # idempotent
    env = {DISCOVERY_RANGE: "OFF", PROFILES_FILE: "/elsewhere/lan.xml"}
    confine_dds_to_loopback(env)
    assert env[DISCOVERY_RANGE] == "OFF" and env[PROFILES_FILE] == str(profile_path())
    env = {DISCOVERY_RANGE: "SUBNET"}
    confine_dds_to_loopback(env)
    assert env[DISCOVERY_RANGE] == "LOCALHOST"
    env = {LAN_OPT_IN: "1", DISCOVERY_RANGE: "SUBNET"}
    assert confine_dds_to_loopback(env) == {} and env == {LAN_OPT_IN: "1", DISCOVERY_RANGE: "SUBNET"}


def test_node_env_for_children():
    lib = os.path.join(sys.prefix, "lib")
    base = {"PATH": "/usr/bin", BOOTSTRAP_FLAG: "1", "LD_LIBRARY_PATH": f"/x:{lib}"}
    env = node_env(47, base)
    assert env["ROS_DOMAIN_ID"] == "47" and env[DISCOVERY_RANGE] == "LOCALHOST"
    assert env[PROFILES_FILE] == str(profile_path())
    assert env["PATH"].split(os.pathsep)[0] == os.path.join(sys.prefix, "bin")
    assert sys.prefix in env["AMENT_PREFIX_PATH"].split(os.pathsep)
    assert env[BOOTSTRAP_FLAG] == "1" and env["LD_LIBRARY_PATH"] == f"/x:{lib}"
    # the mark without the library path would break `import rclpy` in the child: dropped
    env = node_env(47, {BOOTSTRAP_FLAG: "1"})
    assert BOOTSTRAP_FLAG not in env
    assert base[BOOTSTRAP_FLAG] == "1" and "ROS_DOMAIN_ID" not in base  # base untouched
