"""Hostile udp_multicast datagrams for a plant server: what python-can's udp_multicast
receive path must survive (tests/hil/test_serve_hostile.py, benchmarks/fuzz_serve.py).

:func:`datagram` returns one datagram of a random kind (:data:`KINDS`): random bytes, not msgpack,
truncated and bit-flipped packs, msgpack that is not a map or has unknown keys or
random-typed values, a classic frame with 12 data bytes, valid random frames, valid
frames of the plant's input messages with garbage payloads, and valid frames whose
channel string carries a line break, spaces or a non-string. Send them with
:func:`sender` to a group and port (inside a private network namespace only).
"""

from __future__ import annotations

import random
import socket

import msgpack

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
PLANT_INPUT_IDS = (0x100, 0x101, 0x300)
PLANT_OWN_IDS = (0x180, 0x280, 0x281, 0x400)
CHANNELS = ("x\n(0.000000) vcan0 7FF#DEADBEEF", "two words", "tab\there", "", "\r\n",
            "a" * 300, 7, -1, [1, 2], {"a": 1}, b"bytes", None, 1.5, True)


def _frame_dict(rng: random.Random) -> dict:
    fd = rng.random() < 0.7
    ext = rng.random() < 0.2
    n = rng.choice(FD_LENGTHS) if fd else rng.randint(0, 8)
    pick = rng.random()
    if pick < 0.4:
        arb = rng.choice(PLANT_INPUT_IDS)
    elif pick < 0.5:
        arb = rng.choice(PLANT_OWN_IDS)
    else:
        arb = rng.randrange(1 << 29 if ext else 1 << 11)
    remote = not fd and rng.random() < 0.05
    return {"timestamp": rng.random() * 1e9, "arbitration_id": arb, "is_extended_id": ext,
            "is_remote_frame": remote, "is_error_frame": rng.random() < 0.03,
            "channel": None, "dlc": n, "data": b"" if remote else rng.randbytes(n),
            "is_fd": fd, "bitrate_switch": fd and rng.random() < 0.5,
            "error_state_indicator": fd and rng.random() < 0.1}


def _random_value(rng: random.Random, depth: int = 0):
    k = rng.randrange(9 if depth < 2 else 6)
    if k == 0:
        return None
    if k == 1:
        return rng.random() < 0.5
    if k == 2:
        return rng.randint(-(1 << 63), (1 << 64) - 1)
    if k == 3:
        return rng.uniform(-1e20, 1e20) if rng.random() < 0.9 else float("nan")
    if k == 4:
        return rng.randbytes(rng.randint(0, 80)).decode("latin-1")
    if k == 5:
        return rng.randbytes(rng.randint(0, 80))
    if k == 6:
        return [_random_value(rng, depth + 1) for _ in range(rng.randint(0, 5))]
    if k == 7:
        return {str(i): _random_value(rng, depth + 1) for i in range(rng.randint(0, 4))}
    return msgpack.ExtType(rng.randint(0, 127), rng.randbytes(rng.randint(0, 10)))


def _pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def datagram(rng: random.Random) -> tuple[str, bytes]:
    """(kind, datagram) of a random kind."""
    kind = rng.choice(KINDS)
    if kind == "random bytes":
        return kind, rng.randbytes(rng.randint(0, 200))
    if kind == "not msgpack":
        return kind, b"\xc1" + rng.randbytes(rng.randint(0, 40))     # 0xc1: never used
    if kind == "truncated":
        p = _pack(_frame_dict(rng))
        return kind, p[:rng.randrange(len(p))]
    if kind == "bit flip":
        p = bytearray(_pack(_frame_dict(rng)))
        for _ in range(rng.randint(1, 4)):
            p[rng.randrange(len(p))] ^= 1 << rng.randrange(8)
        return kind, bytes(p)
    if kind == "not a map":
        return kind, _pack(_random_value(rng, 1) if rng.random() < 0.8 else 42)
    if kind == "unknown key":
        d = _frame_dict(rng)
        if rng.random() < 0.5:
            d["is_rx"] = False                  # a known key: a frame that claims "sent"
        else:
            d[rng.choice(("foo", "x", ""))] = 1
        return kind, _pack(d)
    if kind == "random types":
        d = _frame_dict(rng)
        for key in rng.sample(list(d), rng.randint(1, 4)):
            d[key] = _random_value(rng)
        return kind, _pack(d)
    if kind == "classic 12 bytes":
        d = _frame_dict(rng)
        d.update(is_fd=False, bitrate_switch=False, error_state_indicator=False, dlc=12,
                 data=rng.randbytes(12), is_remote_frame=False)
        return kind, _pack(d)
    if kind == "channel":
        d = _frame_dict(rng)
        d["channel"] = rng.choice(CHANNELS)
        return kind, _pack(d)
    return kind, _pack(_frame_dict(rng))                              # "valid frame"


KINDS = ("random bytes", "not msgpack", "truncated", "bit flip", "not a map",
         "unknown key", "random types", "classic 12 bytes", "channel", "valid frame",
         "valid frame")


def sender(group: str, port: int):
    """A function sending one datagram to the multicast group (TTL 1, loopback on)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    dest = (group, port)

    def send(data: bytes) -> None:
        s.sendto(data, dest)

    send.close = s.close
    return send
