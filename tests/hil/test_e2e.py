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
