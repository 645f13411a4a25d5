"""``amt-hil vcan-setup``: create and raise a virtual CAN interface (Linux SocketCAN).

As root, runs ``ip link add dev CHANNEL type vcan`` (skipped if the interface
already exists, so running it twice is harmless) and ``ip link set CHANNEL up``,
with ``mtu 72`` under ``--fd`` (CAN FD frames; the powertrain DBC is CAN FD only).

When that is not possible (not root, ``ip`` missing, the vcan kernel module not
loaded, no permission inside a container) it changes nothing, says why (with the
``ip`` command's own error message) and prints the commands to run by hand::

    sudo modprobe vcan
    sudo ip link add dev vcan0 type vcan
    sudo ip link set vcan0 mtu 72 up

and exits with code 1. Every ``ip`` call has a timeout, so the command never hangs.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass

from hil.errors import UsageError


#: seconds one ``ip`` call may take before it is killed
IP_TIMEOUT_S = 5.0
#: MTU of a CAN FD interface (struct canfd_frame); classic CAN is 16
FD_MTU = 72

_IFNAME = re.compile(r"[A-Za-z0-9_.-]{1,15}")   # Linux IFNAMSIZ - 1; no '/', ':', blanks


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("vcan-setup", help="create and raise a virtual CAN interface "
                       "(or print the commands)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("channel", nargs="?", default="vcan0", metavar="CHANNEL",
                   help="interface name [vcan0]")
    p.add_argument("--fd", action="store_true",
                   help=f"CAN FD: set mtu {FD_MTU} (needed for the powertrain DBC)")
    p.set_defaults(func=run)


def manual_commands(channel: str, fd: bool) -> list[str]:
    """The commands that set the interface up by hand."""
    mtu = f" mtu {FD_MTU}" if fd else ""
    return ["sudo modprobe vcan",
            f"sudo ip link add dev {channel} type vcan",
            f"sudo ip link set {channel}{mtu} up"]


def run(args: argparse.Namespace) -> int:
    channel = args.channel
    if not _IFNAME.fullmatch(channel) or channel in (".", ".."):
        raise UsageError("CHANNEL", f"{channel!r} is not a network "
                         "interface name (1-15 letters, digits, '_', '.', '-')")
    euid = os.geteuid()
    if euid != 0:
        return _manual(channel, args.fd, f"not running as root (effective uid {euid})")
    if shutil.which("ip") is None:
        return _manual(channel, args.fd, "the ip command (iproute2) is not on PATH")

    created = False
    show = _ip("link", "show", "dev", channel)
    if show.failure:
        return _manual(channel, args.fd, show.failure)
    if show.returncode != 0:
        add = _ip("link", "add", "dev", channel, "type", "vcan")
        if add.failure:
            return _manual(channel, args.fd, add.failure)
        if add.returncode != 0 and "File exists" not in add.stderr:
            return _manual(channel, args.fd, _failed(add) + _hint(add.stderr))
        created = add.returncode == 0
    up = _ip("link", "set", channel, *(("mtu", str(FD_MTU)) if args.fd else ()), "up")
    if up.failure:
        return _manual(channel, args.fd, up.failure)
    if up.returncode != 0:
        return _manual(channel, args.fd, _failed(up) + _hint(up.stderr))
    what = "created and raised" if created else "already existed, raised"
    print(f"{channel}: {what}" + (f" with mtu {FD_MTU} (CAN FD)" if args.fd else ""))
    return 0


@dataclass(frozen=True)
class _Result:
    argv: tuple[str, ...]
    returncode: int | None
    stderr: str
    failure: str | None     # the command could not run to completion at all


def _ip(*argv: str) -> _Result:
    """Run ``ip ARGV`` with a timeout; on timeout its whole process group is killed."""
    cmd = ("ip", *argv)
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    except OSError as err:
        return _Result(cmd, None, "", f"`{' '.join(cmd)}` could not be started: {err}")
    try:
        _, err_text = proc.communicate(timeout=IP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()
        return _Result(cmd, None, "", f"`{' '.join(cmd)}` timed out after {IP_TIMEOUT_S:g} s "
                       "and was killed")
    return _Result(cmd, proc.returncode, err_text.strip(), None)


def _failed(res: _Result) -> str:
    return (f"`{' '.join(res.argv)}` failed (exit code {res.returncode}): "
            f"{res.stderr or '(no message)'}")


def _hint(stderr: str) -> str:
    text = stderr.lower()
    if "not supported" in text or "unknown device type" in text:
        return " -- the vcan kernel module is missing or not loaded"
    if "not permitted" in text:
        return " -- no permission (root without CAP_NET_ADMIN, e.g. in a container)"
    return ""


def _manual(channel: str, fd: bool, reason: str) -> int:
    print(f"amt-hil vcan-setup: cannot set up {channel}: {reason}", file=sys.stderr)
    print(f"set up {channel} by hand:")
    for line in manual_commands(channel, fd):
        print(f"  {line}")
    return 1
