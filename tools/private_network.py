"""Run a command in a private network namespace, so udp_multicast stays on this host.

python-can's udp_multicast sends through the default route's interface (eth0 on
these machines, TTL 1): traffic onto the local network. Tests and benchmarks that
use it run inside a fresh network namespace instead (``unshare -n`` as root,
``unshare -rn`` as a normal user with user namespaces) whose only interface is loopback, with multicast enabled and
routed there (DESIGN.md, "Facts about these machines"). Runs are then isolated from
each other as well, and a send+receive is cheaper than through eth0.

Used by tests/conftest.py (tests marked ``private_network``) and by the benchmarks
that start udp_multicast nodes.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys

INSIDE = "AMT_HIL_PRIVATE_NETWORK"      # set to 1 in processes inside the namespace
SETUP = ("ip link set lo up && ip link set lo multicast on "
         "&& ip route add 224.0.0.0/4 dev lo")


def inside() -> bool:
    """True in a process started by :func:`prefix` (or one of its children)."""
    return os.environ.get(INSIDE) == "1"


FLAVOURS = (("unshare", "-n"), ("unshare", "-rn"))   # root; a user in a user namespace


@functools.cache
def _working() -> tuple[tuple[str, ...] | None, str]:
    """(the first unshare invocation that can set the namespace up, why none can)."""
    missing = [tool for tool in ("unshare", "ip") if shutil.which(tool) is None]
    if missing:
        return None, f"{' and '.join(missing)} not found"
    errors = []
    for flavour in FLAVOURS:
        probe = subprocess.run([*flavour, "--", "sh", "-c", SETUP], capture_output=True,
                               text=True)
        if probe.returncode == 0:
            return flavour, ""
        errors.append(f"{' '.join(flavour)}: {probe.stderr.strip() or probe.returncode}")
    return None, "; ".join(errors)


def unavailable() -> str:
    """Why no private network namespace can be made here ("" if one can)."""
    return _working()[1]


def prefix() -> list[str]:
    """argv prefix that runs a command in a new namespace with multicast on loopback;
    the command sees INSIDE=1 (pass env=environment()). Call unavailable() first."""
    flavour = _working()[0] or FLAVOURS[0]
    return [*flavour, "--", "sh", "-c", f'{SETUP} && exec "$@"', "sh"]


def environment(base: dict[str, str] | None = None) -> dict[str, str]:
    return {**(os.environ if base is None else base), INSIDE: "1"}


def reexec_inside() -> None:
    """Replace this process by itself inside a private network namespace, unless it
    already is in one; exit 2 with the reason if none can be made here (never fall
    back to sending onto the network)."""
    if inside():
        return
    why = unavailable()
    if why:
        print(f"{sys.argv[0]}: needs a private network namespace for udp_multicast "
              f"(so nothing leaves this machine): {why}", file=sys.stderr)
        sys.exit(2)
    argv = prefix() + [sys.executable, *sys.argv]
    os.execvpe(argv[0], argv, environment())
