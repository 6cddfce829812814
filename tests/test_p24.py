"""The RehaStim P24 path: science_mode_4 (the client under test) against the emulated device.

The emulator is written from Hasomed's C definitions, not from science_mode_4: these tests check
that the two agree on every byte the library sends (framing, stuffing, CRC, packet numbers, the
mid-level update's fields), that the device answers bad input with its error packets, and that
the driver keeps fesknee's promises on it -- one acknowledged update per period, inside the
envelope, ending stopped. The loop and fault tests are in ``tests/test_p24_loop.py``.
"""

from __future__ import annotations

import binascii
import logging
import math
import os
import select
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

logging.getLogger("science_mode_4").disabled = True  # its console log (the driver filters it the same way)
sm = pytest.importorskip("science_mode_4")

from fesknee.lab.stimulators.base import StimulatorError  # noqa: E402
from fesknee.lab.stimulators.p24 import P24Device  # noqa: E402
from fesknee.lab.stimulators.p24_emulator import (  # noqa: E402
    Cmd,
    FrameReader,
    Level,
    P24Emulator,
    Result,
    decode_ml_update,
    decode_point,
    frame,
)
from fesknee.model.params import load_subject  # noqa: E402
from fesknee.model.stimulation import OFF, Stim  # noqa: E402
from fesknee.safety.envelope import P24, Envelope  # noqa: E402

S = load_subject("healthy")
ENV = Envelope.from_subject(S, device=P24)
ACK = 5.0  # where a late answer is not the test: the pseudo-terminal's delivery on a loaded machine (docs/lab.md)


def encode(packet, number: int) -> bytes:
    packet.number = number
    return sm.Protocol.packet_to_bytes(packet)


def answers(emu: P24Emulator, data: bytes, n: int = 1, timeout: float = 2.0) -> list[tuple[int, int, bytes]]:
    """Write ``data`` as the PC (on the pty's slave) and read ``n`` answers, parsed by the library."""
    os.write(emu.slave, data)
    buf, out, end = b"", [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        r, _, _ = select.select([emu.slave], [], [], 0.01)
        if r:
            buf += os.read(emu.slave, 4096)
        while (found := sm.Protocol.find_packet_in_buffer(buf)) is not None:
            out.append(sm.Protocol.extract_packet_data(buf[found[0] : found[1] + 1]))
            buf = buf[found[1] + 1 :]
    return out


# -- the bytes: the library's encoder against Hasomed's definitions ---------------------------------


def test_a_point_is_laid_out_as_hasomeds_smpt_insert_ll_point():
    # 300 us, 55.5 mA: time 0x12C in the top 12 bits, (2 I + 300) = 411 = 0x19B in the next 10
    raw = bytes((0x12, 0xC6, 0x6C, 0x00))
    assert bytes(sm.ChannelPoint(300, 55.5).get_data()) == raw
    assert decode_point(raw) == (300, 55.5)
    assert decode_point(bytes(sm.ChannelPoint(4095, -130.0).get_data())) == (4095, -130.0)


@settings(max_examples=25, deadline=None)
@given(st.binary(max_size=64))
def test_the_checksum_is_crc16_xmodem_as_the_library_computes_it(data):
    assert binascii.crc_hqx(data, 0) == sm.Crc16.crc16_xmodem(data)


channel_config = st.tuples(
    st.integers(0, 15),
    st.integers(1, 16383),  # the device's range of periods (ms)
    st.lists(st.tuples(st.integers(0, 4095), st.integers(-300, 300)), min_size=1, max_size=16),
)


def _update_round_trip(channels, number):
    config = [
        None
        if c is None
        else sm.MidLevelChannelConfiguration(True, c[0], c[1], [sm.ChannelPoint(t, k / 2) for t, k in c[2]])
        for c in channels
    ]
    packet = sm.PacketMidLevelUpdate()
    packet.channel_configuration = config
    [pkt] = FrameReader().feed(encode(packet, number), 0.0)
    assert (pkt.error, pkt.command, pkt.number) == ("", Cmd.ML_UPDATE, number)
    expected = {
        i + 1: (c[0], float(c[1]), [(t, k / 2) for t, k in c[2]]) for i, c in enumerate(channels) if c is not None
    }
    assert decode_ml_update(bytes(pkt.data)) == expected


updates = (st.lists(st.none() | channel_config, min_size=1, max_size=8), st.integers(0, 63))


@settings(max_examples=40, deadline=None)
@given(*updates)
def test_every_update_the_library_encodes_is_decoded_field_by_field(channels, number):
    _update_round_trip(channels, number)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None)
@given(*updates)
def test_every_update_the_library_encodes_is_decoded_field_by_field_many(channels, number):
    _update_round_trip(channels, number)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(sorted(c.value for c in Cmd)), st.integers(0, 63), st.binary(min_size=1, max_size=40))
def test_every_frame_the_device_sends_is_one_the_library_reads(command, number, data):
    # (every answer carries a result byte: the library does not find a frame without data, 12 bytes)
    raw = frame(command, number, data)
    found = sm.Protocol.find_packet_in_buffer(b"\x00\x0f" + raw)
    assert found is not None and sm.Protocol.is_valid_packet_data(raw)
    assert sm.Protocol.extract_packet_data(raw) == (command, number, data)
    [pkt] = FrameReader().feed(raw, 0.0)  # and the emulator reads its own
    assert (pkt.command, pkt.number, bytes(pkt.data), pkt.error) == (command, number, data, "")


@settings(max_examples=30, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 63))
def test_garbage_never_hides_the_next_sound_frame(noise, number):
    packet = encode(sm.PacketGeneralGetStimStatus(), number)
    reader = FrameReader()
    got = reader.feed(noise, 0.0) + reader.feed(packet, 0.0)
    assert got and (got[-1].command, got[-1].number, got[-1].error) == (Cmd.GET_STIM_STATUS, number, "")


# -- the device: answers, errors, state machine, watchdog --------------------------------------------


@pytest.fixture
def emu():
    with P24Emulator() as e:  # in this process: the test plays the PC on the pty's slave side
        yield e


def test_unknown_and_corrupt_packets_get_the_devices_error_answers(emu):
    factory = sm.PacketFactory()
    unknown = frame(1000, 7)  # a 10-bit command number that does not exist
    [(cmd, nr, data)] = answers(emu, unknown)
    ack = factory.create_packet_with_data(cmd, nr, data)
    assert (cmd, nr) == (Cmd.UNKNOWN_COMMAND, 7) and ack.result_error == sm.ResultAndError.INVALID_CMD_ERROR
    corrupt = bytearray(encode(sm.PacketMidLevelInit(), 8))
    corrupt[-2] ^= 0x01  # a payload bit flipped: the checksum fails
    [(cmd, nr, data)] = answers(emu, bytes(corrupt))
    assert cmd == Cmd.GENERAL_ERROR and factory.create_packet_with_data(cmd, nr, data).result_error == 1
    assert emu.level == Level.UNINITIALIZED  # the corrupt init was not executed
    cut = encode(sm.PacketMidLevelInit(), 9)[:-1]  # its stop byte lost, then a sound frame
    got = answers(emu, cut + encode(sm.PacketGeneralGetStimStatus(), 10), n=2)
    assert [(c, n) for c, n, _ in got] == [(Cmd.GENERAL_ERROR, 9), (Cmd.GET_STIM_STATUS_ACK, 10)]
    assert [p.error for p in emu.packets] == ["", "checksum", "truncated", ""]
    assert emu._thread.is_alive()


def test_the_levels_state_machine_and_parameter_errors(emu):
    def result(packet, number):
        [(cmd, nr, data)] = answers(emu, encode(packet, number))
        assert (cmd, nr) == (packet.command + 1, number)
        return data[0]

    def update(current=20.0, period=25, pw=200):
        p = sm.PacketMidLevelUpdate()
        p.channel_configuration = [
            sm.MidLevelChannelConfiguration(
                True, 0, period, [sm.ChannelPoint(pw, current), sm.ChannelPoint(pw, -current)]
            )
        ]
        return p

    assert result(update(), 1) == Result.NOT_INITIALIZED  # an update before the init
    assert result(sm.PacketMidLevelStop(), 2) == Result.NOT_INITIALIZED
    init = sm.PacketMidLevelInit()
    init.do_stop_on_all_errors = True
    assert result(init, 3) == Result.OK and emu.level == Level.ML_INITIALIZED and emu.stop_all_on_error
    assert result(sm.PacketLowLevelInit(), 4) == Result.NOT_INITIALIZED  # another level is active
    assert result(update(current=130.5), 5) == Result.PARAMETER_ERROR  # beyond +-130 mA
    assert result(update(period=0), 6) == Result.PARAMETER_ERROR
    assert result(update(pw=4000, period=8), 7) == Result.PARAMETER_ERROR  # the pulses fill the period
    assert not emu.deliveries  # nothing refused was delivered
    assert result(update(), 8) == Result.OK and emu.level == Level.ML_RUNNING and emu.stimulating
    assert emu.deliveries[-1].channels == {1: (20.0, 200.0, 40.0)}
    assert result(sm.PacketMidLevelStop(), 9) == Result.OK and emu.level == Level.UNINITIALIZED
    assert not emu.stimulating and emu.deliveries[-1].kind == "stop"


def test_the_watchdog_wants_the_keepalive_not_an_update():
    with P24Emulator(watchdog_timeout=0.2) as emu:
        init = sm.PacketMidLevelInit()
        assert answers(emu, encode(init, 1))[0][2][0] == 0
        p = sm.PacketMidLevelUpdate()
        p.channel_configuration = [sm.MidLevelChannelConfiguration(True, 0, 25, [sm.ChannelPoint(200, 20.0)])]
        results = []
        for n in range(2, 8):  # updates alone, 0.1 s apart: 0.6 s
            results.append(answers(emu, encode(p, n))[0][2][0])
            time.sleep(0.1)
        first, stop = emu.deliveries[0], [d for d in emu.deliveries if d.kind == "watchdog_stop"]
        assert stop and 0.2 <= stop[0].t - first.t <= 0.35  # the keep-alive's timeout from the first update
        assert not emu.stimulating and emu.level == Level.UNINITIALIZED
        assert results[:2] == [0, 0] and results[-1] == Result.NOT_INITIALIZED  # it left the mid level
        assert answers(emu, encode(init, 10))[0][2][0] == 0
        assert answers(emu, encode(p, 11))[0][2][0] == 0
        for n in range(12, 18):  # with the keep-alive, 0.1 s apart: it stimulates on
            assert answers(emu, encode(sm.PacketMidLevelGetCurrentData(), n))[0][2][0] == 0
            time.sleep(0.1)
        assert emu.stimulating


# -- the driver on the device ------------------------------------------------------------------------


def test_connect_stops_a_stimulation_left_running_then_updates_and_stops(emu):
    old = P24Device(emu.port, ack_timeout=ACK)
    old.open()
    old.send((Stim(30.0, 250.0, 40.0), OFF))  # a crashed run: never stopped
    old.close()
    assert emu.stimulating
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    try:
        names = [p.name for p in emu.packets]
        assert names[names.index("ML_UPDATE") + 1 :][:3] == ["GET_STIM_STATUS", "ML_STOP", "GET_DEVICE_ID"]
        assert not emu.stimulating and dev.device_id == "P24EMULATE"
        dev.send((Stim(55.5, 300.0, 40.0), OFF), 0.0)
        dev.send((OFF, Stim(30.0, 250.0, 40.0)), 0.01)
        dev.stop()
    finally:
        dev.close()
    updates = [d for d in emu.deliveries if d.kind == "update"]
    assert updates[-2].channels == {1: (55.5, 300.0, 40.0)}
    assert updates[-2].points == {1: [(300, 55.5), (300, -55.5)]}  # biphasic, symmetric
    assert updates[-1].channels == {2: (30.0, 250.0, 40.0)}
    assert emu.deliveries[-1].kind == "stop" and not emu.stimulating
    assert [c for _, c in dev.delivered] == [(Stim(55.5, 300.0, 40.0), OFF), (OFF, Stim(30.0, 250.0, 40.0)), (OFF, OFF)]


def test_without_an_envelope_current_and_phase_are_rounded_down_to_the_devices_steps(emu):
    dev = P24Device(emu.port, ack_timeout=ACK)
    dev.open()
    try:
        dev.send((Stim(55.99, 300.9, 40.0), OFF))
        dev.send((Stim(0.4, 300.0, 40.0), OFF))  # below the 0.5 mA step: off
    finally:
        dev.stop()
        dev.close()
    updates = [d for d in emu.deliveries if d.kind == "update"]
    assert updates[0].channels == {1: (55.5, 300.0, 40.0)} and updates[1].channels == {}


def test_commands_outside_the_envelope_never_reach_the_port(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    try:
        n = len(emu.packets)
        for bad in [
            (Stim(120.0, 300.0, 40.0), OFF),
            (Stim(math.nan, 300.0, 40.0), OFF),
            (Stim(50.2, 300.0, 40.0), OFF),  # between two current steps
            (Stim(40.0, 300.0, 40.0), Stim(40.0, 300.0, 40.0)),  # co-contraction
        ]:
            with pytest.raises(ValueError, match="outside the envelope"):
                dev.send(bad)
        time.sleep(0.05)
        assert len(emu.packets) == n
    finally:
        dev.stop()
        dev.close()


def test_frequencies_the_device_cannot_honour_and_bad_channels_are_refused():
    with pytest.raises(ValueError, match=r"30 Hz is 33.33 ms: use 29.4118 Hz \(34 ms\) or 30.303 Hz \(33 ms\)"):
        P24Device("/dev/null", frequency=30.0)
    with pytest.raises(ValueError, match="within"):
        P24Device("/dev/null", frequency=500.0)
    with pytest.raises(ValueError, match="channels"):
        P24Device("/dev/null", channels=(1, 1))
    assert P24Device("/dev/null", frequency=50.0).period_ms == 20.0


def test_an_error_answer_a_late_answer_and_a_silent_port_are_link_faults(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=0.3)
    dev.open()
    emu.fail_updates(Result.PARAMETER_ERROR)
    with pytest.raises(StimulatorError, match="refused MidLevelUpdate: PARAMETER_ERROR"):
        dev.send((Stim(20.0, 200.0, 40.0), OFF))
    emu.delay_acks(1.0, count=1)
    t = time.monotonic()
    with pytest.raises(StimulatorError, match="no acknowledgement of MidLevelUpdate within 300 ms"):
        dev.send((Stim(20.0, 200.0, 40.0), OFF))
    assert 0.3 <= time.monotonic() - t < 0.9
    with pytest.raises(StimulatorError, match="link is down"):
        dev.send((OFF, OFF))
    dev.stop()  # written and acknowledged: the device still hears
    dev.close()
    assert emu.deliveries[-1].kind == "stop" and not emu.stimulating
    silent = P24Emulator().start()
    silent.disconnect()
    quiet = P24Device(silent.port, connect_timeout=0.3)
    t = time.monotonic()
    with pytest.raises(StimulatorError, match="start-up"):
        quiet.open()
    assert time.monotonic() - t < 1.5
    quiet.close()
    silent.close()


def test_an_electrode_error_reported_by_the_keepalive_ends_the_run(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK, keepalive=0.05)
    dev.open()
    try:
        dev.send((Stim(30.0, 250.0, 40.0), OFF))
        emu.electrode_error(1)
        assert not emu.stimulating  # the device stopped the channel itself
        time.sleep(0.06)
        with pytest.raises(StimulatorError, match=r"stopped channels \[\(1, 'ELECTRODE_ERROR'\)\]"):
            dev.send((Stim(30.0, 250.0, 40.0), OFF))
    finally:
        dev.stop()
        dev.close()


def test_the_emergency_stop_from_another_thread_is_written_at_once_and_final(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    dev.send((Stim(30.0, 250.0, 40.0), OFF))
    th = threading.Thread(target=dev.emergency_stop, args=(1.0,))
    th.start()
    th.join(1.0)
    assert emu.wait_for(lambda e: not e.stimulating)
    with pytest.raises(StimulatorError, match="dead-man"):
        dev.send((Stim(30.0, 250.0, 40.0), OFF))
    dev.stop()  # nothing more: the stop was written
    dev.close()
    assert [d.kind for d in emu.deliveries] == ["update", "stop"] and dev.tripped_at == 1.0
    assert [w for w, _ in dev.written].count("MidLevelStop") == 1
