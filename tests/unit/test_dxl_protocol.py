"""Protocol 2.0 framing of the servo emulator: CRC, stuffing and the stream parser."""

from hypothesis import given
from hypothesis import strategies as st

from pliant.hardware.sitl import protocol2 as p2

# ROBOTIS e-manual, Protocol 2.0, instruction and status packet examples (ID 1/2, an XM430-W210:
# model 1030, firmware 38; present positions 166 and 2079). Each ends with its CRC.
EMANUAL = {
    "ping": "FF FF FD 00 01 03 00 01 19 4E",
    "ping_status": "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D",
    "read_present_position": "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15",
    "read_status": "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0",
    "write_goal_512": "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89",
    "write_status": "FF FF FD 00 01 04 00 55 00 A1 0C",
    "sync_read_1_2": "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA",
    "sync_read_status_2": "FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE",
    "sync_write_150_170": "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
}


def test_crc_matches_the_emanual_examples():
    for name, hexs in EMANUAL.items():
        b = bytes.fromhex(hexs)
        assert p2.crc16(b[:-2]) == b[-2] | b[-1] << 8, name


def test_build_reproduces_the_emanual_packets():
    assert p2.build(1, p2.PING).hex(" ").upper() == EMANUAL["ping"]
    assert p2.status(1, 0, bytes([0x06, 0x04, 0x26])).hex(" ").upper() == EMANUAL["ping_status"]
    assert p2.build(1, p2.READ, bytes([0x84, 0, 4, 0])).hex(" ").upper() == EMANUAL["read_present_position"]
    assert p2.status(1, 0, (166).to_bytes(4, "little")).hex(" ").upper() == EMANUAL["read_status"]
    sw = bytes([0x74, 0, 4, 0, 1]) + (150).to_bytes(4, "little") + bytes([2]) + (170).to_bytes(4, "little")
    assert p2.build(0xFE, p2.SYNC_WRITE, sw).hex(" ").upper() == EMANUAL["sync_write_150_170"]


def test_crc_agrees_with_the_sdk_implementation():
    from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

    ph = Protocol2PacketHandler()
    data = bytes(range(256)) * 3
    assert p2.crc16(data) == ph.updateCRC(0, list(data), len(data))


def test_stuffing_inserts_fd_after_ff_ff_fd():
    assert p2.stuff(b"\xff\xff\xfd\x01") == b"\xff\xff\xfd\xfd\x01"
    assert p2.stuff(b"\xff\xff\xff\xfd") == b"\xff\xff\xff\xfd\xfd"
    assert p2.unstuff(b"\xff\xff\xfd\xfd\x01") == b"\xff\xff\xfd\x01"


@given(st.binary(max_size=64))
def test_stuffing_round_trips_and_never_leaves_a_header(body):
    s = p2.stuff(body)
    assert p2.unstuff(s) == body
    assert b"\xff\xff\xfd\x00" not in s


@given(
    st.lists(
        st.tuples(st.integers(0, 252), st.integers(0, 0x93), st.binary(max_size=40)), min_size=1, max_size=6
    ),
    st.binary(max_size=8),
    st.integers(1, 17),
)
def test_parser_recovers_packets_from_any_chunking(packets, garbage, chunk):
    stream = garbage.replace(b"\xff", b"") + b"".join(p2.build(i, ins, prm) for i, ins, prm in packets)
    parser = p2.StreamParser()
    got = []
    for k in range(0, len(stream), chunk):
        got += parser.feed(stream[k : k + chunk])
    assert [(g.dxl_id, g.instruction, g.params) for g in got] == packets


def test_parser_flags_a_corrupt_crc():
    pkt = bytearray(p2.build(1, p2.PING))
    pkt[-1] ^= 0xFF
    (got,) = p2.StreamParser().feed(bytes(pkt))
    assert got.instruction == -1 and got.dxl_id == 1
