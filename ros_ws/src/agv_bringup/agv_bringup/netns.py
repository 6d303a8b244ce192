"""Two hosts on one machine: a vehicle computer and a desk computer as two Linux network namespaces
joined by a veth pair (a stand-in for two hosts on a LAN), for ``scripts/agv run --split``.

Each namespace has its loopback and one end of the pair, an address on a /24 of its own and the
multicast route on the pair, so DDS discovery (multicast, SUBNET range) and data (UDP unicast) cross
the link as they would cross a switch. The namespaces are named after the run's PID
(``agvsplit-<pid>-vehicle``, ``agvsplit-<pid>-desk``); deleting one deletes its end of the pair.
A run that was killed before it could delete them leaves them behind: the next split run deletes
those whose PID is no longer alive (they are this tool's, by name; nothing else is touched).

The nodes of a host start under ``ip netns exec`` (the node's PID is the one the runner holds:
``ip`` execs it). The runner's own ROS node joins the desk host by ``setns(2)`` on its thread for
the run and returns to the namespace it came from afterwards.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
from pathlib import Path

HOSTS = ("vehicle", "desk")
PREFIX = "agvsplit"
NETNS_DIR = Path("/run/netns")
CLONE_NEWNET = 0x40000000


class SplitUnavailable(RuntimeError):
    """This machine cannot make the namespaces (the reason says why)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


def unavailable_reason() -> str | None:
    """None when network namespaces and veth pairs can be made here, else why not."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (or CAP_SYS_ADMIN and CAP_NET_ADMIN)"
    probe = f"{PREFIX}-probe-{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    try:
        veth = _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False)
        if veth.returncode != 0:
            return f"a veth pair cannot be made: {veth.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def sweep_stale() -> list:
    """Delete the namespaces of split runs whose runner is gone; their names."""
    gone = []
    for ns in (NETNS_DIR.iterdir() if NETNS_DIR.is_dir() else ()):
        m = re.fullmatch(rf"{PREFIX}-(\d+)-(\w+)", ns.name)
        if m is None:
            continue
        pid = int(m.group(1))
        try:
            os.kill(pid, 0)
            continue                      # its runner is alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        _ip("netns", "del", ns.name, check=False)
        gone.append(ns.name)
    return gone


class SplitHosts:
    """The two namespaces of one run (a context manager: made on entry, deleted on exit)."""

    def __init__(self, subnet_octet: int | None = None):
        pid = os.getpid()
        self.names = {h: f"{PREFIX}-{pid}-{h}" for h in HOSTS}
        self.octet = subnet_octet if subnet_octet is not None else 100 + pid % 100
        self.addresses = {"vehicle": f"10.231.{self.octet}.1", "desk": f"10.231.{self.octet}.2"}
        self.veth = {"vehicle": f"agv{pid % 100000}v", "desk": f"agv{pid % 100000}d"}
        self.made: list[str] = []

    def __enter__(self) -> "SplitHosts":
        try:
            self.make()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.remove()

    def make(self) -> None:
        sweep_stale()
        for host, ns in self.names.items():
            _ip("netns", "add", ns)
            self.made.append(ns)
        v, d = self.veth["vehicle"], self.veth["desk"]
        _ip("-n", self.names["vehicle"], "link", "add", v, "type", "veth", "peer", "name", d,
            "netns", self.names["desk"])
        for host, ns in self.names.items():
            dev = self.veth[host]
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{self.addresses[host]}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)     # DDS discovery (multicast)

    def remove(self) -> None:
        for ns in reversed(self.made):
            _ip("netns", "del", ns, check=False)
        self.made.clear()

    def prefix(self, host: str) -> list:
        """The command prefix that starts a process on ``host``."""
        return ["ip", "netns", "exec", self.names[host]]

    def link(self) -> dict:
        """The link's device and address on each side (for the run's report)."""
        return {h: (self.veth[h], self.addresses[h]) for h in HOSTS}

    def enter(self, host: str):
        """Move the calling thread into ``host``'s namespace; returns the function that moves it
        back (threads started in between stay on ``host``: start the ROS context after this)."""
        libc = ctypes.CDLL(None, use_errno=True)
        back = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        there = os.open(str(NETNS_DIR / self.names[host]), os.O_RDONLY)
        try:
            if libc.setns(there, CLONE_NEWNET) != 0:
                err = ctypes.get_errno()
                raise OSError(err, f"setns into {self.names[host]}: {os.strerror(err)}")
        except BaseException:
            os.close(back)
            raise
        finally:
            os.close(there)

        def restore() -> None:
            try:
                if libc.setns(back, CLONE_NEWNET) != 0:
                    err = ctypes.get_errno()
                    raise OSError(err, f"setns back: {os.strerror(err)}")
            finally:
                os.close(back)
        return restore
