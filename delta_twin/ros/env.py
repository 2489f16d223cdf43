"""Keep DDS on this machine unless the user asks for a LAN (no rclpy import here).

With its defaults Fast DDS announces itself by multicast on every network interface.
delta_twin confines it to loopback by default, with both measures that were found to work
(shared/ros2-without-apt.md, "Keep DDS on this machine"):

- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: the RMW turns multicast discovery off and
  announces only to 127.0.0.1;
- ``FASTDDS_DEFAULT_PROFILES_FILE`` = the shipped ``config/fastdds_localhost.xml``:
  shared memory plus UDPv4 allowed on 127.0.0.1 only, no builtin transports, initial peer
  127.0.0.1.

Both are read when the first DDS participant is created, i.e. by ``rclpy.init``, so
:func:`confine_dds_to_loopback` must run before that: every node's ``main()`` calls it first,
and the tests call it at import. Setting ``DELTA_TWIN_DDS_LAN=1`` (or true/yes/on) leaves
the environment as the user set it, for a robot on a LAN.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import MutableMapping

LAN_OPT_IN = "DELTA_TWIN_DDS_LAN"
DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
PROFILES_FILE = "FASTDDS_DEFAULT_PROFILES_FILE"
PROFILE_NAME = "fastdds_localhost.xml"
# ranges at least as tight as LOCALHOST: kept as the user set them
_TIGHT_RANGES = ("LOCALHOST", "OFF")
# set by ros-wheels-bootstrapper after it has put the ROS libraries on LD_LIBRARY_PATH
BOOTSTRAP_FLAG = "_ROS_WHEELS_BOOTSTRAP_COMPLETE"


def lan_opted_in(environ: MutableMapping[str, str] = os.environ) -> bool:
    """True when the user set DELTA_TWIN_DDS_LAN to 1/true/yes/on."""
    return environ.get(LAN_OPT_IN, "").strip().lower() in ("1", "true", "yes", "on")


def profile_path() -> Path:
    """The shipped loopback-only Fast DDS profile (source tree or installed share/)."""
    from delta_twin.io.config import config_dir

    return config_dir() / PROFILE_NAME


def confine_dds_to_loopback(environ: MutableMapping[str, str] = os.environ) -> dict:
    """Set the two variables that keep DDS on loopback; returns what was set ({} if opted out).

    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` becomes LOCALHOST unless it already is LOCALHOST or OFF;
    ``FASTDDS_DEFAULT_PROFILES_FILE`` always becomes the shipped profile (a profile of the
    user's own could open the LAN; use ``DELTA_TWIN_DDS_LAN=1`` for that). Call it before
    ``rclpy.init``: the variables are read when the DDS participant is created.
    """
    if lan_opted_in(environ):
        return {}
    changes = {}
    if environ.get(DISCOVERY_RANGE, "").strip().upper() not in _TIGHT_RANGES:
        changes[DISCOVERY_RANGE] = "LOCALHOST"
    profile = str(profile_path())
    if environ.get(PROFILES_FILE) != profile:
        changes[PROFILES_FILE] = profile
    environ.update(changes)
    return changes


def _package_root() -> str:
    """The folder holding the delta_twin package (so children import this very source)."""
    return str(Path(__file__).resolve().parents[2])


def node_env(domain_id: int, base: MutableMapping[str, str] | None = None, **extra: str) -> dict:
    """An environment for a child process that runs a delta_twin node (tests, tools).

    A copy of ``base`` (default: this process's environment), DDS confined to loopback (unless
    opted in to a LAN), ``ROS_DOMAIN_ID`` set, this interpreter's prefix on ``PATH`` and
    ``AMENT_PREFIX_PATH``, and the package's source root first on ``PYTHONPATH``.

    The ROS wheels' bootstrapper marks a process with ``_ROS_WHEELS_BOOTSTRAP_COMPLETE=1`` once
    it has set ``LD_LIBRARY_PATH``; a child that inherits the mark without the library path
    cannot import rclpy. The mark is kept only when ``LD_LIBRARY_PATH`` holds this prefix's
    ``lib`` (the child then starts without a re-exec); otherwise it is dropped so that the
    child's bootstrapper sets the path again. ``extra`` entries are set last.
    """
    env = dict(os.environ if base is None else base)
    confine_dds_to_loopback(env)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    prefix = sys.prefix
    env["PATH"] = os.pathsep.join([os.path.join(prefix, "bin")] + [
        p for p in env.get("PATH", "").split(os.pathsep) if p and p != os.path.join(prefix, "bin")])
    ament = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if prefix not in ament:
        ament.append(prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(ament)
    root = _package_root()
    env["PYTHONPATH"] = os.pathsep.join([root] + [
        p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and p != root])
    if env.get(BOOTSTRAP_FLAG):
        libs = env.get("LD_LIBRARY_PATH", "").split(os.pathsep)
        if os.path.join(prefix, "lib") not in libs:
            env.pop(BOOTSTRAP_FLAG, None)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.update({k: str(v) for k, v in extra.items()})
    return env
