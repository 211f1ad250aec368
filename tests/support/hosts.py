"""Two hosts on one machine: network namespaces joined by a veth pair."""

import os
import subprocess

#: Addresses that exist only inside the two namespaces :class:`TwoHosts` creates.
HUB_ADDRESS, CELL_ADDRESS = "10.213.0.1", "10.213.0.2"


class TwoHosts:
    """Network namespaces ``hub`` (10.213.0.1/24) and ``cell`` (10.213.0.2/24) joined by a veth
    pair; nothing outside them is ever addressed."""

    def __init__(self):
        tag = os.getpid()
        self.hub, self.cell = f"vicmpc-hub-{tag}", f"vicmpc-cell-{tag}"
        self.hub_link, self.cell_link = f"vh{tag}"[:15], f"vc{tag}"[:15]
        self.created: list[str] = []

    def _ip(self, *args: str) -> None:
        done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
        if done.returncode != 0:
            raise OSError(f"ip {' '.join(args)}: {done.stderr.strip()}")

    def create(self) -> None:
        for name in (self.hub, self.cell):
            self._ip("netns", "add", name)
            self.created.append(name)
        self._ip("link", "add", self.hub_link, "netns", self.hub, "type", "veth",
                 "peer", "name", self.cell_link, "netns", self.cell)
        for ns, link, address in ((self.hub, self.hub_link, HUB_ADDRESS),
                                  (self.cell, self.cell_link, CELL_ADDRESS)):
            self._ip("-n", ns, "addr", "add", f"{address}/24", "dev", link)
            self._ip("-n", ns, "link", "set", "lo", "up")
            self._ip("-n", ns, "link", "set", link, "up")

    def set_link(self, up: bool) -> None:
        self._ip("-n", self.cell, "link", "set", self.cell_link, "up" if up else "down")

    def delete(self) -> None:
        for name in self.created:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)
        self.created.clear()

    def prefix(self, ns: str) -> list[str]:
        return ["ip", "netns", "exec", ns]
