"""E2E profile 2: the memoized seal and check are cantools' functions, byte for byte."""

from __future__ import annotations

from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.e2e import E2EConfig, E2EReceiver, E2ESender, E2EStatus, profile2_crc

CFG = E2EConfig(message="X", crc_signal="X_CRC", counter_signal="X_Counter",
                data_ids=tuple(range(17, 17 + 7 * 16, 7)), max_delta_counter=2)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=2, max_size=64))
def test_sealed_payload_is_cantools_profile2(payload):
    sealed = E2ESender(CFG).seal(payload)
    data_id = CFG.data_ids[payload[1] & 0x0F]
    assert sealed[1:] == payload[1:]
    assert sealed[0] == compute_profile2_crc(payload, data_id)
    assert check_profile2_crc(sealed, data_id)
    assert E2EReceiver(CFG).check(sealed) is E2EStatus.OK


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=2, max_size=64), st.integers(1, 255))
def test_any_wrong_crc_byte_is_rejected_as_cantools_rejects_it(payload, flip):
    sealed = bytearray(E2ESender(CFG).seal(payload))
    sealed[0] ^= flip
    data_id = CFG.data_ids[sealed[1] & 0x0F]
    assert not check_profile2_crc(bytes(sealed), data_id)
    assert E2EReceiver(CFG).check(bytes(sealed)) is E2EStatus.CRC_ERROR


def test_memo_returns_the_same_crc_on_a_hit():
    body = bytes(range(1, 24))
    first = profile2_crc(body, 17)
    hits = profile2_crc.cache_info().hits
    assert profile2_crc(body, 17) == first == compute_profile2_crc(b"\0" + body, 17)
    assert profile2_crc.cache_info().hits == hits + 1


def _frame(counter: int) -> bytes:
    return E2ESender(CFG).seal(bytes((0, counter & 0x0F)) + bytes(6))


def test_skipped_frames_widen_the_next_counter_window_once():
    """skip(n): n frames received but not checked; the next jump may be up to n more
    than max_delta_counter (2), then the normal window applies again."""
    rx = E2EReceiver(CFG)
    assert rx.check(_frame(0)) is E2EStatus.OK
    rx.skip(3)
    assert rx.check(_frame(5)) is E2EStatus.OK                  # 5 <= 2 + 3
    rx.skip(3)
    assert rx.check(_frame(11)) is E2EStatus.WRONG_SEQUENCE     # 6 > 2 + 3
    assert rx.check(_frame(14)) is E2EStatus.WRONG_SEQUENCE     # window back to 2
    rx.skip(2)
    assert rx.check(_frame(14)) is E2EStatus.REPEATED           # no skip allows a repeat
    rx.skip(13)
    assert rx.check(_frame(14)) is E2EStatus.OK                 # 15 or more: any counter
    rx.skip(1)
    rx.reset()
    assert rx.skipped == 0 and rx.check(_frame(3)) is E2EStatus.OK


def test_a_crc_error_keeps_the_skip_for_the_next_good_frame():
    rx = E2EReceiver(CFG)
    rx.check(_frame(0))
    rx.skip(4)
    bad = bytearray(_frame(3))
    bad[0] ^= 1
    assert rx.check(bytes(bad)) is E2EStatus.CRC_ERROR
    assert rx.check(_frame(6)) is E2EStatus.OK                  # 6 <= 2 + 4
