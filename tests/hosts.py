"""Test hosts: network namespaces on a private bridge, each with its own address and no route to anything else.

The bridge sits in a namespace of its own, so the machine's own namespace has no route to the hosts and
the hosts none to it; traffic goes only between them. Everything made is deleted on the way out, also
when the test fails. Needs root and iproute2 (``ip netns``); :func:`unavailable` says why not.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field


def unavailable() -> str:
    """Why test hosts cannot be made here, or ""."""
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    probe = subprocess.run(["ip", "netns", "list"], capture_output=True)
    if probe.returncode != 0:
        return f"'ip netns' does not work here: {probe.stderr.decode().strip()}"
    return ""


def _ip(*args: str, check: bool = True) -> None:
    result = subprocess.run(["ip", *args], capture_output=True)
    if check and result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.decode().strip()}")


@dataclass
class Host:
    """One test host: a namespace with one interface (``eth0``) on the bridge."""

    name: str
    namespace: str
    address: str
    processes: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def argv(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.namespace, *argv]

    def start(self, argv: list[str], **popen: object) -> subprocess.Popen[bytes]:
        """Start `argv` on this host (stdout and stderr together in a pipe)."""
        process = subprocess.Popen(self.argv(argv), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)  # type: ignore[call-overload]
        self.processes.append(process)
        return process

    def link(self, up: bool) -> None:
        """Cut this host off the network (a real partition), or join it again."""
        _ip("-n", self.namespace, "link", "set", "eth0", "up" if up else "down")


@contextmanager
def make_hosts(*names: str, subnet: int = 231) -> Iterator[dict[str, Host]]:
    """Hosts `names` on 10.<subnet>.<k>.0/24, where k is unique to this process (parallel runs never meet)."""
    tag = f"f{os.getpid() % 100000}"
    k = os.getpid() % 250 + 1
    network = f"{tag}-net"
    hosts = {name: Host(name, f"{tag}-{name}", f"10.{subnet}.{k}.{i + 1}") for i, name in enumerate(names)}
    made: list[str] = []
    try:
        _ip("netns", "add", network)
        made.append(network)
        _ip("-n", network, "link", "add", "br0", "type", "bridge")
        _ip("-n", network, "link", "set", "br0", "up")
        for i, host in enumerate(hosts.values()):
            _ip("netns", "add", host.namespace)
            made.append(host.namespace)
            _ip("-n", host.namespace, "link", "set", "lo", "up")
            # one veth pair per host: eth0 in the host, its peer on the bridge
            _ip("-n", network, "link", "add", f"p{i}", "type", "veth", "peer", "name", "eth0", "netns", host.namespace)
            _ip("-n", network, "link", "set", f"p{i}", "master", "br0", "up")
            _ip("-n", host.namespace, "addr", "add", f"{host.address}/24", "dev", "eth0")
            _ip("-n", host.namespace, "link", "set", "eth0", "up")
        yield hosts
    finally:
        for host in hosts.values():
            for process in host.processes:
                if process.poll() is None:
                    process.kill()
                process.wait()
            # whatever a process started inside the namespace (its children) dies with the namespace's processes
            pids = subprocess.run(["ip", "netns", "pids", host.namespace], capture_output=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
        for namespace in reversed(made):
            _ip("netns", "del", namespace, check=False)
