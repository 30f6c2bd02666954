"""Two "hosts" on one machine: two network namespaces joined by a veth pair (addresses inside them only).

    with TwoHosts() as hosts:
        subprocess.run(hosts.exec("patient", [sys.executable, ...]))

The patient's side is 10.231.0.1/30, the surgeon's 10.231.0.2/30; names carry this process's id, so
concurrent runs do not collide, and everything is deleted on exit (deleting a namespace deletes its end
of the veth pair, and with it the pair). Needs root (CAP_SYS_ADMIN / CAP_NET_ADMIN): ``unavailable()``
says why not, for a skip. ``tc netem`` on the veth where the kernel has the qdisc (``has_netem``).
"""

from __future__ import annotations

import os
import shutil
import subprocess

PATIENT_ADDR, SURGEON_ADDR = "10.231.0.1", "10.231.0.2"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


def unavailable() -> str | None:
    """None if namespaces can be made here, else the reason."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    probe = f"tipcast-probe-{os.getpid()}"
    r = _ip("netns", "add", probe)
    if r.returncode != 0:
        return f"ip netns add is not permitted here: {r.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


class TwoHosts:
    """The two namespaces and the veth pair between them (a context manager)."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.ns = {"patient": f"tcp-p{tag}", "surgeon": f"tcp-s{tag}"}
        self.dev = {"patient": f"tcpv-p{tag}", "surgeon": f"tcpv-s{tag}"}
        self.addr = {"patient": PATIENT_ADDR, "surgeon": SURGEON_ADDR}

    def __enter__(self) -> TwoHosts:
        try:
            for side in ("patient", "surgeon"):
                self._check(_ip("netns", "add", self.ns[side]))
            self._check(_ip("link", "add", self.dev["patient"], "netns", self.ns["patient"], "type", "veth",
                            "peer", "name", self.dev["surgeon"], "netns", self.ns["surgeon"]))
            for side in ("patient", "surgeon"):
                ns = self.ns[side]
                self._check(_ip("-n", ns, "addr", "add", f"{self.addr[side]}/30", "dev", self.dev[side]))
                self._check(_ip("-n", ns, "link", "set", self.dev[side], "up"))
                self._check(_ip("-n", ns, "link", "set", "lo", "up"))
        except BaseException:
            self.__exit__()
            raise
        return self

    @staticmethod
    def _check(r: subprocess.CompletedProcess) -> None:
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(r.args)}: {r.stderr.strip()}")

    def has_netem(self) -> bool:
        r = subprocess.run(["ip", "netns", "exec", self.ns["patient"], "tc", "qdisc", "add", "dev",
                            self.dev["patient"], "root", "netem", "delay", "0ms"], capture_output=True)
        if r.returncode == 0:
            subprocess.run(["ip", "netns", "exec", self.ns["patient"], "tc", "qdisc", "del", "dev",
                            self.dev["patient"], "root"], capture_output=True)
        return r.returncode == 0

    def exec(self, side: str, argv: list[str]) -> list[str]:
        """``argv`` run inside ``side``'s namespace."""
        return ["ip", "netns", "exec", self.ns[side], *argv]

    def __exit__(self, *exc: object) -> None:
        for ns in self.ns.values():
            _ip("netns", "del", ns)
