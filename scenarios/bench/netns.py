"""Machines for a bench, made of Linux network namespaces: ``hosts`` namespaces, each with a veth
link to a bridge in a namespace of its own and an address on it (10.78.0.1, .2, ...), removed
again on close. Needs root and ``ip netns`` (``sff bench --cluster --netns``)."""

from __future__ import annotations

import os
import signal
import subprocess
import uuid


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip()}")


class Machines:
    def __init__(self, hosts: int) -> None:
        tag = uuid.uuid4().hex[:6]
        self.bridge = f"sffb-{tag}-br"
        self.names = [f"sffb-{tag}-h{h}" for h in range(hosts)]
        self.processes: list[subprocess.Popen] = []
        try:
            _ip("netns", "add", self.bridge)
            _ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.bridge, "link", "set", "br0", "up")
            for h, ns in enumerate(self.names):
                outer, inner = f"b{tag}{h}o", f"b{tag}{h}i"
                _ip("netns", "add", ns)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("link", "add", outer, "type", "veth", "peer", "name", inner)
                _ip("link", "set", outer, "netns", self.bridge)
                _ip("link", "set", inner, "netns", ns)
                _ip("-n", self.bridge, "link", "set", outer, "master", "br0")
                _ip("-n", self.bridge, "link", "set", outer, "up")
                _ip("-n", ns, "addr", "add", f"{self.address(h)}/24", "dev", inner)
                _ip("-n", ns, "link", "set", inner, "up")
        except BaseException:
            self.close()
            raise

    @staticmethod
    def address(host: int) -> str:
        return f"10.78.0.{host + 1}"

    def start(self, host: int, argv: list[str], **kwargs) -> subprocess.Popen:
        """A process in host's namespace (its own process group: close() ends it)."""
        process = subprocess.Popen(["ip", "netns", "exec", self.names[host], *argv], start_new_session=True, **kwargs)
        self.processes.append(process)
        return process

    def close(self) -> None:
        for process in self.processes:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            process.wait(timeout=20)
        for ns in [*self.names, self.bridge]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
