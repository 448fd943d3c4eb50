"""Every Ray instance the project starts by itself listens on 127.0.0.1 only."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tadpol.cluster import is_loopback_address, is_loopback_ip

# A fresh process: the probe starts its own Ray the way `tadpol train` and `study run` do,
# then lists the listening sockets of that Ray's processes (and its own).
PROBE = """
import json, os, ray
from tadpol.cluster import init_ray, listening_addresses, ray_process_ids

init_ray(num_cpus=1, include_dashboard=False, log_to_driver=False)
@ray.remote
def where():
    return ray.util.get_node_ip_address()
node = ray.get(where.remote())
session = ray._private.worker.global_worker.node.get_session_dir_path()
pids = ray_process_ids(session) | {os.getpid()}
print(json.dumps({"node": node, "gcs": ray.get_runtime_context().gcs_address,
                  "listening": listening_addresses(pids)}))
ray.shutdown()
"""


@pytest.mark.slow
def test_a_local_ray_instance_binds_to_the_loopback_only(tmp_path):
    import json

    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                         timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert found["node"] == "127.0.0.1"
    assert found["gcs"].startswith("127.0.0.1:")
    names = {name for name, _, _ in found["listening"]}
    assert {"gcs_server", "raylet"} <= names, found["listening"]  # the check saw Ray's servers
    exposed = [entry for entry in found["listening"] if not is_loopback_ip(entry[1])]
    assert not exposed, f"listening beyond the loopback: {exposed}"


@pytest.mark.parametrize("address, loopback", [
    ("127.0.0.1:6379", True), ("http://127.0.0.1:8265", True), ("localhost:1", True),
    ("::1", True), ("10.0.0.3:6379", False), ("head.example:6379", False), (None, False)])
def test_loopback_addresses_are_told_apart(address, loopback):
    assert is_loopback_address(address) is loopback
