"""The node executables run as installed: no activated virtual environment, no PYTHONPATH.

``<prefix>/lib/delta_twin/<node>`` (where ``ros2 run`` looks) is started with a bare PATH (the
system's, without this interpreter's bin/), no VIRTUAL_ENV and no PYTHONPATH: it must find the
interpreter it was installed for and start. DDS stays on loopback, ROS_DOMAIN_ID 71.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from delta_twin.ros.env import node_env

from ros_harness import stop_process  # noqa: E402

EXECUTABLE = Path(sys.prefix) / "lib" / "delta_twin" / "trajectory"


@pytest.mark.skipif(not EXECUTABLE.is_file(), reason="the package is not installed into this interpreter's prefix "
                    "(make test installs it)")
def test_installed_node_starts_without_an_activated_environment(tmp_path):
    env = node_env(71)
    for key in ("PYTHONPATH", "VIRTUAL_ENV"):
        env.pop(key, None)
    env["PATH"] = "/usr/bin:/bin"
    assert EXECUTABLE.read_text().startswith("#!/bin/sh")        # not `#!/usr/bin/env python3`
    log = tmp_path / "trajectory.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(EXECUTABLE), "--ros-args"], cwd=tmp_path, env=env,
                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            text = log.read_text(errors="replace")
            if "[trajectory]" in text:
                break
            time.sleep(0.2)
        text = log.read_text(errors="replace")
        assert proc.poll() is None, f"the node exited ({proc.returncode}):\n{text}"
        assert "ModuleNotFoundError" not in text and "[trajectory]" in text, text
    finally:
        stop_process(proc, 10.0)
