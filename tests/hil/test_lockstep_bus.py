"""The lockstep virtual bus delivers what python-can's virtual bus delivers."""

from __future__ import annotations

import itertools

import can

from hil.lockstep_bus import LockstepVirtualBus

_channels = itertools.count()
FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "dlc",
          "data", "is_fd", "bitrate_switch", "error_state_indicator", "is_rx", "channel")


def _frames():
    yield can.Message(arbitration_id=0x180, data=bytes(range(24)), is_fd=True,
                      bitrate_switch=True, is_extended_id=False)
    yield can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True)
    yield can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=4,
                      is_extended_id=False)


def test_every_receiver_gets_the_frame_virtual_bus_would_deliver():
    ch = f"lockstep-{next(_channels)}"
    tx = LockstepVirtualBus(channel=ch)
    ours = [LockstepVirtualBus(channel=ch) for _ in range(2)]
    plain = can.Bus(interface="virtual", channel=ch)
    ref_ch = f"lockstep-{next(_channels)}"
    ref_tx = can.Bus(interface="virtual", channel=ref_ch)
    ref_rx = can.Bus(interface="virtual", channel=ref_ch)
    try:
        for msg in _frames():
            tx.send(msg)
            ref_tx.send(msg)
            want = ref_rx.recv(timeout=0)
            for bus in (*ours, plain):
                got = bus.recv(timeout=0)
                for f in FIELDS:
                    want_f = ch if f == "channel" else getattr(want, f)
                    assert getattr(got, f) == want_f, f
            assert tx.recv(timeout=0) is None          # not its own frames by default
    finally:
        for b in (tx, *ours, plain, ref_tx, ref_rx):
            b.shutdown()


def test_own_frames_when_asked_are_marked_tx_and_plain_senders_reach_it():
    ch = f"lockstep-{next(_channels)}"
    tx = LockstepVirtualBus(channel=ch, receive_own_messages=True)
    plain = can.Bus(interface="virtual", channel=ch)
    try:
        tx.send(can.Message(arbitration_id=1, data=b"\x05", is_extended_id=False))
        own, other = tx.recv(timeout=0), plain.recv(timeout=0)
        assert own.is_rx is False and other.is_rx is True and own.data == other.data
        plain.send(can.Message(arbitration_id=2, data=b"\x06", is_extended_id=False))
        assert tx.recv(timeout=0).arbitration_id == 2
    finally:
        tx.shutdown()
        plain.shutdown()
