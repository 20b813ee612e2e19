"""Dynamixel Protocol 2.0 framing: CRC-16, byte stuffing, packet building and a streaming parser.

Used by the servo emulator (:mod:`pliant.hardware.sitl.dxl_emulator`); the driver uses dynamixel-sdk, so the
two sides of every SITL and interop test are independent implementations.

Packet: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS... | CRC_L CRC_H`` where LEN counts the
instruction, the (stuffed) parameters and the CRC. Stuffing: inside INST..PARAMS every ``FF FF FD``
is followed by an extra ``FD``. The CRC (polynomial 0x8005, initial 0, no reflection) covers the
header through the last parameter byte, after stuffing.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE

PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
REBOOT = 0x08
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
BULK_READ = 0x92
BULK_WRITE = 0x93

# Status error byte (low 7 bits) and the hardware alert flag.
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80


def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in ``body`` (instruction + parameters)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        out.append(body[i])
        if (
            body[i] == 0xFD
            and len(out) >= 3
            and out[-3] == 0xFF
            and out[-2] == 0xFF
            and i + 1 < n
            and body[i + 1] == 0xFD
        ):
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


def build(dxl_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """A complete packet (instruction or status) with stuffing and CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([dxl_id & 0xFF, length & 0xFF, length >> 8])
    pkt = head + body
    c = crc16(pkt)
    return pkt + bytes([c & 0xFF, c >> 8])


def status(dxl_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    return build(dxl_id, STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    dxl_id: int
    instruction: int
    params: bytes  # unstuffed
    raw: bytes


class StreamParser:
    """Feed bytes, get complete packets. Garbage before a header is skipped; a packet whose CRC
    fails is reported as ``Packet(instruction=-1)`` (a servo answers it with a CRC error when it can
    read the ID)."""

    MAX_LEN = 1024

    def __init__(self) -> None:
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        self.buf += data
        out: list[Packet] = []
        while True:
            i = self.buf.find(HEADER)
            if i < 0:
                # keep a possible partial header at the end
                keep = 3 if len(self.buf) >= 3 else len(self.buf)
                del self.buf[: len(self.buf) - keep]
                return out
            if i > 0:
                del self.buf[:i]
            if len(self.buf) < 7:
                return out
            length = self.buf[5] | (self.buf[6] << 8)
            if length < 3 or length > self.MAX_LEN:
                del self.buf[:1]  # not a real header
                continue
            total = 7 + length
            if len(self.buf) < total:
                return out
            raw = bytes(self.buf[:total])
            del self.buf[:total]
            c = raw[-2] | (raw[-1] << 8)
            if crc16(raw[:-2]) != c:
                out.append(Packet(raw[4], -1, b"", raw))
                continue
            body = unstuff(raw[7:-2])
            out.append(Packet(raw[4], body[0], body[1:], raw))
