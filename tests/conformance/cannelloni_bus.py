"""A python-can bus speaking cannelloni UDP, version 2: the link the
project's master and drive-emu use, so that python-canopen can sit on it.

The packet layout, as the cannelloni tunnel documents it
(doc/udp_format.md of the cannelloni project) and as
crates/hand-io/src/cannelloni.rs implements it; everything big-endian:

    header   u8 version = 2, u8 op_code = 0 (DATA), u8 seq_no, u16 count
    frame    u32 can_id (Linux flags: EFF 0x80000000, RTR 0x40000000,
             ERR 0x20000000), u8 len (bit 7 = CAN FD: a u8 flags byte
             follows), then len data bytes, none for an RTR frame, whose
             len is its DLC.

Classic CAN only: a CAN FD frame is refused on decoding, as the Rust side
refuses it.
"""

from __future__ import annotations

import collections
import select
import socket
import struct
import threading
from typing import Deque, List, Optional, Sequence, Tuple

import can

VERSION = 2
OP_DATA = 0
HEADER = struct.Struct(">BBBH")
FRAME_HEAD = struct.Struct(">IB")
CAN_EFF_FLAG = 0x8000_0000
CAN_RTR_FLAG = 0x4000_0000
CAN_ERR_FLAG = 0x2000_0000
CANFD_FRAME = 0x80
# 100 frames of at most 13 bytes stay within one 1500-byte Ethernet MTU,
# as on the Rust side.
MAX_FRAMES_PER_PACKET = 100


class MalformedPacket(ValueError):
    """A datagram that is not a cannelloni version 2 data packet."""


def linux_can_id(msg: can.Message) -> int:
    """The Linux can_id of a python-can message: identifier and flags."""
    can_id = msg.arbitration_id & (0x1FFF_FFFF if msg.is_extended_id else 0x7FF)
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    return can_id


def encode(seq: int, messages: Sequence[can.Message]) -> bytes:
    """One data packet carrying `messages`."""
    if len(messages) > MAX_FRAMES_PER_PACKET:
        raise ValueError(f"{len(messages)} frames do not fit one packet")
    out = bytearray(HEADER.pack(VERSION, OP_DATA, seq & 0xFF, len(messages)))
    for m in messages:
        if m.is_fd:
            raise ValueError("CAN FD frames are not carried: the link is classic CAN")
        can_id = linux_can_id(m)
        out += FRAME_HEAD.pack(can_id, m.dlc)
        if not m.is_remote_frame:
            out += bytes(m.data[: m.dlc])
    return bytes(out)


def decode(buf: bytes) -> Tuple[int, List[can.Message]]:
    """The sequence number and the frames of one data packet."""
    if len(buf) < HEADER.size:
        raise MalformedPacket(f"{len(buf)} bytes is shorter than the 5-byte header")
    version, op_code, seq, count = HEADER.unpack_from(buf)
    if version != VERSION:
        raise MalformedPacket(f"cannelloni version {version}, not {VERSION}")
    if op_code != OP_DATA:
        raise MalformedPacket(f"op code {op_code} is not DATA (0)")
    at = HEADER.size
    messages = []
    for k in range(count):
        if at + FRAME_HEAD.size > len(buf):
            raise MalformedPacket(f"packet ends inside the header of frame {k} of {count}")
        can_id, length = FRAME_HEAD.unpack_from(buf, at)
        at += FRAME_HEAD.size
        if length & CANFD_FRAME:
            raise MalformedPacket(f"frame {k} is CAN FD; the link is classic CAN")
        if length > 8:
            raise MalformedPacket(f"frame {k} has length {length} > 8")
        remote = bool(can_id & CAN_RTR_FLAG)
        data = b""
        if not remote:
            if at + length > len(buf):
                raise MalformedPacket(f"packet ends inside the data of frame {k} of {count}")
            data = bytes(buf[at : at + length])
            at += length
        extended = bool(can_id & CAN_EFF_FLAG)
        messages.append(
            can.Message(
                arbitration_id=can_id & (0x1FFF_FFFF if extended else 0x7FF),
                is_extended_id=extended,
                is_remote_frame=remote,
                is_error_frame=bool(can_id & CAN_ERR_FLAG),
                dlc=length,
                data=data,
            )
        )
    if at != len(buf):
        raise MalformedPacket(f"{len(buf) - at} bytes left over after {count} frames")
    return seq, messages


class CannelloniBus(can.BusABC):
    """A cannelloni UDP endpoint as a python-can bus.

    `channel` is the local address "IP:PORT" to bind (port 0: any free
    port). With `remote` ("IP:PORT") every frame goes there; without it the
    source of the first packet received becomes the peer (the gateway side:
    how drive-emu finds its master), and sending before that fails.

    Each frame sent is one packet, as a gateway forwards frames one by one;
    a packet from another address than the peer's is dropped and counted.
    """

    def __init__(self, channel: str = "127.0.0.1:0", remote: Optional[str] = None, **kwargs):
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(_address(channel))
        self._sock.setblocking(False)
        self._peer = _address(remote) if remote else None
        self._send_lock = threading.Lock()
        self._seq = 0
        self._pending: Deque[can.Message] = collections.deque()
        self.packets_sent = 0
        self.packets_received = 0
        self.dropped_packets = 0
        self.channel_info = f"cannelloni UDP on {self.local_address}"
        super().__init__(channel=channel, **kwargs)

    @property
    def local_address(self) -> Tuple[str, int]:
        return self._sock.getsockname()

    @property
    def peer(self) -> Optional[Tuple[str, int]]:
        return self._peer

    def set_peer(self, address: str) -> None:
        """Sends to `address` ("IP:PORT") from now on, and accepts only its packets."""
        self._peer = _address(address)

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        peer = self._peer
        if peer is None:
            raise can.CanOperationError(
                "no cannelloni peer yet: nothing has been received, and no remote was given"
            )
        with self._send_lock:
            packet = encode(self._seq, [msg])
            self._seq = (self._seq + 1) & 0xFF
            try:
                self._sock.sendto(packet, peer)
            except ConnectionRefusedError:
                # Loopback with nobody listening yet: a lost frame, as on CAN.
                return
            self.packets_sent += 1

    def _recv_internal(self, timeout: Optional[float]) -> Tuple[Optional[can.Message], bool]:
        if not self._pending:
            readable, _, _ = select.select([self._sock], [], [], timeout)
            if readable:
                self._drain()
        if self._pending:
            return self._pending.popleft(), False
        return None, False

    def _drain(self) -> None:
        while True:
            try:
                buf, src = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue
            if self._peer is None:
                self._peer = src
            if src != self._peer:
                self.dropped_packets += 1
                continue
            try:
                _, messages = decode(buf)
            except MalformedPacket:
                self.dropped_packets += 1
                continue
            self.packets_received += 1
            self._pending.extend(messages)

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def _address(text: str) -> Tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{text!r}: give an address as IP:PORT")
    return host, int(port)
