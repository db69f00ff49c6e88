"""The cannelloni codec of the test bus, against bytes written from the
format's description, and a loopback round trip between two buses."""

import can
import pytest

from cannelloni_bus import CannelloniBus, MalformedPacket, decode, encode


def frames():
    return [
        can.Message(arbitration_id=0x080, is_extended_id=False, data=b""),
        can.Message(
            arbitration_id=0x601,
            is_extended_id=False,
            data=bytes([0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]),
        ),
        can.Message(arbitration_id=0x18DA_F110, is_extended_id=True, data=b"\xab\xcd"),
        can.Message(arbitration_id=0x701, is_extended_id=False, is_remote_frame=True, dlc=1),
    ]


WIRE = bytes(
    [0x02, 0x00, 0x2A, 0x00, 0x04]  # version 2, DATA, seq 0x2A, 4 frames
    + [0x00, 0x00, 0x00, 0x80, 0x00]  # SYNC, no data
    + [0x00, 0x00, 0x06, 0x01, 0x08, 0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]
    + [0x98, 0xDA, 0xF1, 0x10, 0x02, 0xAB, 0xCD]  # EFF flag set
    + [0x40, 0x00, 0x07, 0x01, 0x01]  # RTR: DLC 1, no data bytes
)


def test_encodes_the_specified_bytes():
    assert encode(0x2A, frames()) == WIRE


def test_decodes_what_it_encodes():
    seq, got = decode(WIRE)
    assert seq == 0x2A
    for g, want in zip(got, frames()):
        assert g.equals(want, timestamp_delta=None), (g, want)
    assert len(got) == 4


@pytest.mark.parametrize(
    "packet, says",
    [
        (bytes([2, 0, 0]), "shorter"),
        (bytes([1, 0, 0, 0, 0]), "version 1"),
        (bytes([2, 1, 0, 0, 0]), "op code 1"),
        (bytes([2, 0, 0, 0, 1, 0, 0, 1, 0x23]), "inside the header"),
        (bytes([2, 0, 0, 0, 1, 0, 0, 1, 0x23, 3, 1, 2]), "inside the data"),
        (bytes([2, 0, 0, 0, 1, 0, 0, 1, 0x23, 0x88, 0, 1, 2]), "CAN FD"),
        (bytes([2, 0, 0, 0, 1, 0, 0, 1, 0x23, 9]), "length 9"),
        (bytes([2, 0, 0, 0, 0, 0xFF]), "left over"),
    ],
)
def test_refuses_malformed_packets(packet, says):
    with pytest.raises(MalformedPacket, match=says):
        decode(packet)


def test_loopback_round_trip_learns_the_peer():
    gateway = CannelloniBus("127.0.0.1:0")
    host, port = gateway.local_address
    master = CannelloniBus("127.0.0.1:0", remote=f"{host}:{port}")
    try:
        with pytest.raises(can.CanOperationError, match="no cannelloni peer"):
            gateway.send(frames()[0])
        for m in frames():
            master.send(m)
        got = [gateway.recv(timeout=5) for _ in frames()]
        for g, want in zip(got, frames()):
            assert g is not None and g.equals(want, timestamp_delta=None), (g, want)
        assert gateway.peer == master.local_address
        assert gateway.packets_received == 4
        gateway.send(can.Message(arbitration_id=0x701, is_extended_id=False, data=b"\x05"))
        back = master.recv(timeout=5)
        assert back.arbitration_id == 0x701 and bytes(back.data) == b"\x05"
        assert master.recv(timeout=0.01) is None
    finally:
        gateway.shutdown()
        master.shutdown()
