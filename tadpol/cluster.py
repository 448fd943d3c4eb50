"""Starting and joining Ray so that a machine's own Ray listens on the loopback address only.

Every Ray instance this project starts by itself (`tadpol train`, `study run` without
RAY_ADDRESS, the tests, the rehearsal cluster) binds its GCS, raylets, workers and dashboard to
127.0.0.1: a GCS reachable from the network runs whatever code it is sent, which is the exposure
Ray's security guide warns about.

Why a setting is needed at all: Ray (2.60) resolves a loopback node address to the host's
network address before it starts or joins a node (`resolve_ip_for_localhost`), so
`ray.init(_node_ip_address="127.0.0.1")` alone still binds to the host's address, and a driver
told `127.0.0.1:PORT` dials HOST_IP:PORT. The resolution is skipped when Ray believes it is not
running a multi-node cluster, which is what RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 says (its name
comes from the platforms where that is the default); set in a process before it starts or joins
Ray, and inherited by the processes Ray starts from it, it keeps every address on the loopback.
A cluster of real machines (RAY_ADDRESS naming a routable host) is not affected.
"""

from __future__ import annotations

import os

LOOPBACK = "127.0.0.1"
# Ray's switch for "resolve localhost to the host's address" (see the module docstring).
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
# A local instance starts no Python workers ahead of work. Ray's default starts one per CPU when
# the driver connects, for tasks; everything this project runs is an actor (trials, env runners,
# reward services), and Ray gives each actor a worker of its own, so those sat idle for the
# instance's life: about a second of CPU each to start, and 0.6 s of CPU each per idle minute
# (measured on 2 cores).
LOCAL_SYSTEM_CONFIG = {"prestart_worker_first_driver": False, "enable_worker_prestart": False}


def is_loopback_address(address: str | None) -> bool:
    """True for 'localhost', '127.x.y.z' or '::1', with or without a port or an http:// scheme."""
    if not address:
        return False
    host = address.split("://")[-1]
    host = host.rsplit(":", 1)[0] if host.count(":") == 1 else host
    return host in ("localhost", "[::1]") or is_loopback_ip(host)


def keep_loopback() -> None:
    """Make this process (and the Ray processes it starts) keep loopback addresses as given."""
    os.environ.update(LOOPBACK_ENV)
    import sys

    if "ray" in sys.modules:
        # ray read the variable at import; the constant is looked up at each resolution.
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = False


def init_ray(**kwargs) -> None:
    """ray.init for this project: join the cluster RAY_ADDRESS names, or start a local instance
    bound to 127.0.0.1. Keyword arguments go to ray.init."""
    import ray

    address = kwargs.get("address") or os.environ.get("RAY_ADDRESS")
    if address and address != "local":
        if is_loopback_address(address):
            keep_loopback()  # a loopback cluster (the rehearsal): dial 127.0.0.1 as given
        ray.init(**kwargs)
        return
    keep_loopback()  # before the node starts: its processes inherit this environment
    kwargs.pop("address", None)
    # address="local": a new instance always. Without an address Ray joins whatever cluster
    # `ray start` last recorded on this machine (/tmp/ray/ray_current_cluster): another user's
    # run, or a rehearsal cluster left up, running its own code and holding its own actors.
    system_config = {**LOCAL_SYSTEM_CONFIG, **kwargs.pop("_system_config", {})}
    ray.init(address="local", _node_ip_address=LOOPBACK, _system_config=system_config, **kwargs)


def listening_addresses(pids: set[int]) -> list[tuple[str, str, int]]:
    """(process name, address, port) of every listening TCP socket of the given processes."""
    import psutil

    out = []
    for conn in psutil.net_connections(kind="inet"):
        if conn.status == psutil.CONN_LISTEN and conn.pid in pids:
            try:
                name = psutil.Process(conn.pid).name()
            except psutil.NoSuchProcess:
                continue
            out.append((name, conn.laddr.ip, conn.laddr.port))
    return sorted(out)


def ray_process_ids(marker: str) -> set[int]:
    """Pids of one Ray instance's processes (gcs_server, raylets, workers, agents, dashboard):
    those whose command line names `marker` (its temp or session dir), with their children."""
    import psutil

    pids = set()
    for proc in psutil.process_iter(["cmdline"]):
        try:
            if marker in " ".join(proc.info["cmdline"] or []):
                pids.add(proc.pid)
                pids.update(child.pid for child in proc.children(recursive=True))
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return pids


def is_loopback_ip(ip: str) -> bool:
    """127.0.0.0/8, ::1, and 127.x seen through an IPv6 socket (::ffff:127.x)."""
    return ip.startswith(("127.", "::ffff:127.")) or ip == "::1"
