"""A throw-away multi-host topology from Linux network namespaces (tests only, needs root).

::

        namespace M (master)                 namespace A (solver host a)
        rc<i>m<sfx> 10.231.X.(4i+1)/30 ===== rc<i>h<sfx> 10.231.X.(4i+2)/30
                                   \\
                                    ===== namespace B (solver host b), i = 1, ...

One namespace per host, one veth pair per master-host link, created directly
inside the namespaces (``ip link add ... netns M type veth peer ... netns A``),
so no interface or address ever appears in the caller's namespace and no
traffic leaves the namespaces the topology created. Names carry a random
suffix, so concurrent runs do not collide. :meth:`Topology.destroy` kills
every process left in the namespaces and deletes them (which deletes their
veths); it runs from the fixture's finalizer and from ``atexit``, and is
idempotent.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import secrets
import shutil
import signal
import subprocess
from dataclasses import dataclass, field

__all__ = ["Host", "Topology", "netns_unavailable_reason"]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def netns_unavailable_reason() -> str | None:
    """Why a topology cannot be built here, or None when it can."""
    if os.geteuid() != 0:
        return "needs root (ip netns add)"
    if shutil.which("ip") is None:
        return "needs iproute2's 'ip' command"
    probe = f"rcprobe{secrets.token_hex(3)}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"'ip netns add' fails here: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass(frozen=True)
class Host:
    """A solver host: its namespace, its address, and both ends of its link."""

    name: str
    ns: str
    address: str  # the host's end, 10.231.X.(4i+2)
    master_address: str  # the master's end, 10.231.X.(4i+1)
    host_if: str
    master_if: str


@dataclass
class Topology:
    """Namespace ``master_ns`` linked to one namespace per host (module docstring)."""

    host_names: tuple[str, ...]
    suffix: str = field(default_factory=lambda: secrets.token_hex(3))
    hosts: dict[str, Host] = field(default_factory=dict)
    master_ns: str = ""
    _made: list[str] = field(default_factory=list)

    def create(self) -> Topology:
        atexit.register(self.destroy)
        try:
            self._create()
        except BaseException:
            self.destroy()
            raise
        return self

    def _create(self) -> None:
        net = 1 + secrets.randbelow(250)  # 10.231.<net>.0/24, split into /30 links
        self.master_ns = f"rc-m-{self.suffix}"
        self._add_ns(self.master_ns)
        for i, name in enumerate(self.host_names, start=1):
            ns = f"rc-{i}-{self.suffix}"
            self._add_ns(ns)
            m_if, h_if = f"rc{i}m{self.suffix}", f"rc{i}h{self.suffix}"
            _ip("link", "add", m_if, "netns", self.master_ns, "type", "veth",
                "peer", "name", h_if, "netns", ns)  # fmt: skip
            m_addr, h_addr = f"10.231.{net}.{4 * i + 1}", f"10.231.{net}.{4 * i + 2}"
            for space, ifname, addr in ((self.master_ns, m_if, m_addr), (ns, h_if, h_addr)):
                self.exec_check(space, "ip", "addr", "add", f"{addr}/30", "dev", ifname)
                self.exec_check(space, "ip", "link", "set", ifname, "up")
            self.hosts[name] = Host(name, ns, h_addr, m_addr, h_if, m_if)

    def _add_ns(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._made.append(ns)
        self.exec_check(ns, "ip", "link", "set", "lo", "up")

    @staticmethod
    def exec_argv(ns: str, argv: list[str]) -> list[str]:
        """``argv`` run inside namespace ``ns`` (``ip netns exec`` execs it: same pid)."""
        return ["ip", "netns", "exec", ns, *argv]

    def exec_check(self, ns: str, *argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            self.exec_argv(ns, list(argv)), capture_output=True, text=True, timeout=30, check=True
        )

    def link(self, host: str, up: bool) -> None:
        """Take the host's end of its link down (or up), inside the host's namespace."""
        h = self.hosts[host]
        self.exec_check(h.ns, "ip", "link", "set", h.host_if, "up" if up else "down")

    def destroy(self) -> None:
        """Kill what runs in the namespaces, then delete them (and their veths)."""
        while self._made:
            ns = self._made.pop()
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            _ip("netns", "del", ns, check=False)

    def leftovers(self) -> list[str]:
        """Namespaces or interfaces of this topology still visible from the caller's side."""
        names = _ip("netns", "list", check=False).stdout + _ip("-o", "link", check=False).stdout
        return sorted({w for w in names.split() if self.suffix in w})
