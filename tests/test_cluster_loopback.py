"""Every Ray instance the project starts by itself listens on 127.0.0.1 only."""

from __future__ import annotations

import os

import pytest

from tadpol.cluster import is_loopback_address, is_loopback_ip


@pytest.mark.slow
def test_a_local_ray_instance_binds_to_the_loopback_only(local_ray):
    # The test process's local Ray (conftest), started by tadpol.cluster.init_ray as `tadpol
    # train` and `study run` start theirs: the sockets its processes (and this one) listen on.
    import ray

    from tadpol.cluster import listening_addresses, ray_process_ids

    @ray.remote
    def where():
        return ray.util.get_node_ip_address()

    assert ray.get(where.remote()) == "127.0.0.1"
    assert ray.get_runtime_context().gcs_address.startswith("127.0.0.1:")
    session = ray._private.worker.global_worker.node.get_session_dir_path()
    listening = listening_addresses(ray_process_ids(session) | {os.getpid()})
    names = {name for name, _, _ in listening}
    assert {"gcs_server", "raylet"} <= names, listening  # the check saw Ray's servers
    exposed = [entry for entry in listening if not is_loopback_ip(entry[1])]
    assert not exposed, f"listening beyond the loopback: {exposed}"


@pytest.mark.parametrize("address, loopback", [
    ("127.0.0.1:6379", True), ("http://127.0.0.1:8265", True), ("localhost:1", True),
    ("::1", True), ("10.0.0.3:6379", False), ("head.example:6379", False), (None, False)])
def test_loopback_addresses_are_told_apart(address, loopback):
    assert is_loopback_address(address) is loopback
