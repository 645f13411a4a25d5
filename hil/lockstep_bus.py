"""python-can's virtual bus for single-threaded lockstep runs: one frame, shared.

:class:`can.interfaces.virtual.VirtualBus` deep-copies every frame once per
receiver, so a receiver in another thread may change its copy. A lockstep shift
(plant server, ECU, TCU, driver on one channel: three receivers per frame) spent a
fifth of its time copying. In one thread, with
receivers that only read frames (ours never change a received message), one copy
per send, shared by every receiver, is equivalent. For the same reason its receive
queue is a plain deque instead of a locked ``queue.Queue``, and ``recv`` never
waits: in one thread nothing can arrive while it would.

It joins the same channel registry as :class:`VirtualBus`: plain virtual buses on
the channel (a logger, a test's client) receive its frames and it receives theirs.
"""

from __future__ import annotations

import copy
import queue
import time
from collections import deque

import can
from can.interfaces.virtual import VirtualBus, channels_lock


class _Deque:
    """The part of ``queue.Queue`` that virtual buses use (put, get, qsize), unlocked
    and never blocking (deque appends and pops are atomic under the GIL)."""

    def __init__(self, maxsize: int) -> None:
        self.items: deque = deque()
        self.maxsize = maxsize

    def put(self, item, block: bool = True, timeout: float | None = None) -> None:
        if 0 < self.maxsize <= len(self.items):
            raise queue.Full
        self.items.append(item)

    def get(self, block: bool = True, timeout: float | None = None):
        try:
            return self.items.popleft()
        except IndexError:
            raise queue.Empty from None

    def qsize(self) -> int:
        return len(self.items)


class LockstepVirtualBus(VirtualBus):
    """A :class:`VirtualBus` whose ``send`` hands all receivers one shared frame."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        with channels_lock:                  # swap our Queue for the unlocked one
            fast = _Deque(self.queue.maxsize)
            self.channel[self.channel.index(self.queue)] = fast
            self.queue = fast

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_if_open()
        items = self.queue.items
        return (items.popleft() if items else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        shared = can.Message(
            timestamp=msg.timestamp if self.preserve_timestamps else time.time(),
            arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
            channel=self.channel_id, dlc=msg.dlc, data=bytes(msg.data), is_fd=msg.is_fd,
            is_rx=True, bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator)
        all_sent = True
        for bus_queue in self.channel:
            frame = shared
            if bus_queue is self.queue:
                if not self.receive_own_messages:
                    continue
                frame = copy.copy(shared)
                frame.is_rx = False
            try:
                bus_queue.put(frame, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
