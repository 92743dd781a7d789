"""What a UBX or RTCM3 frame on a receiver's port may look like, before any checksum.

The framer (``drivers.gnss.framer``) skips a binary frame whole only when its checksum
matches; everything else is scanned for NMEA.  A checksum per sync byte would make junk
expensive, so a candidate must first pass its standard's own structure:

* the header: sync bytes, reserved bits, a message number / class and id this module has
  a rule for, and a length the rule allows (exactly, for fixed-length types and UBX count
  rules below 256; within bounds otherwise);
* then what the header alone cannot tell: the length that count fields, masks or strings
  in the payload imply, text that is text (``rtcm_structure``, ``ubx_structure``).

The framer's C scanner (``drivers/gnss/_binscan.c``) checks both from the rows of
``binscan_tables``; the Python checks here decide a candidate that the end of a buffer
cuts off, and the tests compare the two.

Rule tables: RTCM 10403.3 for RTCM3 and u-blox's interface descriptions (u-blox 8 / M8,
F9 HPG, M10) for UBX; every length and count position was checked against pyrtcm 1.2.1's
and pyubx2 1.4.0's field tables.
"""

# no `from __future__ import annotations`: see drivers/gnss/framer.py (start-up)
import re
from array import array
from typing import NamedTuple

# ------------------------------------------------------------------ rules


class Fixed(NamedTuple):
    """A payload length the standard fixes (several: one per message version)."""

    lengths: tuple[int, ...]


class Counted(NamedTuple):
    """RTCM3: ``head_bits + per_bits * count`` bits, padded to whole bytes; the count is the
    ``width``-bit field at bit ``at`` of the payload (its set bits, with ``popcount``)."""

    head_bits: int
    per_bits: int
    at: int
    width: int
    popcount: bool = False


class Strings(NamedTuple):
    """RTCM3: fixed parts (bytes > 0) and strings (0: a count byte, then that many bytes of at
    most ``most_each``) in turn, the payload's whole length."""

    steps: tuple[int, ...]
    most_each: int


class Msm(NamedTuple):
    """RTCM3 MSM1-7: a 169-bit header with satellite, signal and cell masks, then
    ``sat_bits`` per satellite and ``cell_bits`` per cell (RTCM 10403.3, 3.5.12)."""

    sat_bits: int
    cell_bits: int


class Count(NamedTuple):
    """UBX: ``base + per * count``; the count is the byte at payload offset ``at``."""

    base: int
    per: int
    at: int


class Repeat(NamedTuple):
    """UBX MON-VER: ``base + per * k`` bytes up to ``most``, ``k`` not in the payload, all of
    it ASCII strings padded with NUL."""

    base: int
    per: int
    most: int


class Text(NamedTuple):
    """UBX INF-*: an ASCII text payload of at most ``most`` bytes."""

    most: int


RtcmRule = Fixed | Counted | Strings | Msm
UbxRule = Fixed | Count | Repeat | Text

RTCM_SYNC = 0xD3
RTCM_HEADER_BYTES = 5  # sync, 6 reserved bits + 10-bit length, 12-bit message number
RTCM_MAX_PAYLOAD = 1023
# A frame of length 0 is the empty keep-alive frame some casters send; any other frame is
# framed only with a message number of RTCM_RULES below.
_MSM_BITS = {1: (10, 15), 2: (10, 27), 3: (10, 42), 4: (18, 48), 5: (36, 63), 6: (18, 65),
             7: (36, 80)}  # MSM type -> (bits per satellite, bits per cell)
_SSR = {  # SSR number -> (header bits, bits per satellite); the count: 6 bits just before
    1057: (68, 135), 1058: (67, 76), 1060: (68, 205), 1061: (67, 12), 1062: (67, 28),
    1063: (65, 134), 1064: (64, 75), 1066: (65, 204), 1067: (64, 11), 1068: (64, 27),
    1240: (68, 137), 1241: (67, 76), 1243: (68, 207), 1244: (67, 12), 1245: (67, 28),
    1246: (68, 133), 1247: (67, 74), 1249: (68, 203), 1250: (67, 10), 1251: (67, 26),
    1252: (68, 160), 1253: (67, 76), 1255: (68, 230), 1256: (67, 12), 1257: (67, 28),
    1258: (68, 145), 1259: (67, 76), 1261: (68, 215), 1262: (67, 12), 1263: (67, 28),
}
# Message number -> its rule.  A number without one is noise, a real frame of it too: its
# length is free or nests counts (proprietary 4001-4095, code and phase biases 1059/1065/
# 1242..., transformation strings 1021/1022/1300-1302, VTEC 1264, reserved MSM slots), so
# only a checksum per candidate could tell, which junk of that number would make costly.
RTCM_RULES: dict[int, RtcmRule] = {
    1001: Counted(64, 58, 55, 5),  # GPS L1 RTK observables: 5-bit satellite count
    1002: Counted(64, 74, 55, 5),  # ... extended
    1003: Counted(64, 101, 55, 5),  # GPS L1/L2
    1004: Counted(64, 125, 55, 5),  # ... extended
    1005: Fixed((19,)),  # station antenna reference point
    1006: Fixed((21,)),  # ... with antenna height
    1007: Strings((3, 0, 1), 31),  # antenna descriptor, setup id
    1008: Strings((3, 0, 1, 0), 31),  # ... and serial number
    1009: Counted(61, 64, 52, 5),  # GLONASS L1 RTK observables
    1010: Counted(61, 79, 52, 5),  # ... extended
    1011: Counted(61, 107, 52, 5),  # GLONASS L1/L2
    1012: Counted(61, 130, 52, 5),  # ... extended
    1013: Counted(70, 29, 57, 5),  # system parameters: announced messages
    1014: Fixed((15,)),  # network auxiliary station data
    1015: Counted(76, 28, 72, 4),  # GPS ionospheric correction differences
    1016: Counted(76, 36, 72, 4),  # GPS geometric correction differences
    1017: Counted(76, 53, 72, 4),  # GPS combined
    1019: Fixed((61,)),  # GPS ephemeris
    1020: Fixed((45,)),  # GLONASS ephemeris
    1023: Fixed((73,)),  # residuals, ellipsoidal grid
    1024: Fixed((74,)),  # residuals, plane grid
    1025: Fixed((25,)),  # projection parameters
    1026: Fixed((30,)),  # ... LCC2SP
    1027: Fixed((33,)),  # ... OM
    1029: Strings((8, 0), 255),  # Unicode text string: code units
    1030: Counted(56, 49, 51, 5),  # GPS network RTK residual
    1031: Counted(53, 49, 48, 5),  # GLONASS network RTK residual
    1032: Fixed((20,)),  # physical reference station position
    1033: Strings((3, 0, 1, 0, 0, 0, 0), 31),  # receiver and antenna descriptors
    1034: Counted(49, 66, 44, 5),  # GPS network FKP gradient
    1035: Counted(46, 66, 41, 5),  # GLONASS network FKP gradient
    1037: Counted(73, 28, 69, 4),  # GLONASS ionospheric correction differences
    1038: Counted(73, 36, 69, 4),  # GLONASS geometric correction differences
    1039: Counted(73, 53, 69, 4),  # GLONASS combined
    1041: Fixed((61,)),  # NavIC ephemeris
    1042: Fixed((64,)),  # BDS ephemeris
    1044: Fixed((61,)),  # QZSS ephemeris
    1045: Fixed((62,)),  # Galileo F/NAV ephemeris
    1046: Fixed((63,)),  # Galileo I/NAV ephemeris
    1230: Counted(32, 16, 28, 4, popcount=True),  # GLONASS code-phase biases: FDMA mask
    1303: Counted(56, 49, 51, 5),  # BDS network RTK residual
    1304: Counted(56, 49, 51, 5),  # Galileo network RTK residual
    1305: Counted(56, 47, 51, 5),  # QZSS network RTK residual
    **{number: Counted(head, per, head - 6, 6) for number, (head, per) in _SSR.items()},
    # MSM1-7 of GPS, GLONASS, Galileo, SBAS, QZSS, BeiDou, NavIC
    **{base + kind: Msm(*bits) for base in range(1070, 1140, 10)
       for kind, bits in _MSM_BITS.items()},
}

UBX_SYNC1, UBX_SYNC2 = 0xB5, 0x62
UBX_HEADER_BYTES = 6  # sync, class, id, little-endian payload length
UBX_MAX_PAYLOAD = 4096  # RXM-RAWX with 127 measurements; longer claims are noise
_NAV: dict[int, UbxRule] = {  # NAV (0x01); NAV2 (0x29): the ids of _NAV2, same layouts
    0x01: Fixed((20,)),  # POSECEF
    0x02: Fixed((28,)),  # POSLLH
    0x03: Fixed((16,)),  # STATUS
    0x04: Fixed((18,)),  # DOP
    0x05: Fixed((32,)),  # ATT
    0x06: Fixed((52,)),  # SOL
    0x07: Fixed((84, 92)),  # PVT (u-blox 7, later)
    0x09: Fixed((20,)),  # ODO
    0x11: Fixed((20,)),  # VELECEF
    0x12: Fixed((36,)),  # VELNED
    0x13: Fixed((28,)),  # HPPOSECEF
    0x14: Fixed((36,)),  # HPPOSLLH
    0x17: Fixed((116,)),  # PVAT
    0x20: Fixed((16,)),  # TIMEGPS
    0x21: Fixed((20,)),  # TIMEUTC
    0x22: Fixed((20,)),  # CLOCK
    0x23: Fixed((20,)),  # TIMEGLO
    0x24: Fixed((20,)),  # TIMEBDS
    0x25: Fixed((20,)),  # TIMEGAL
    0x26: Fixed((24,)),  # TIMELS
    0x27: Fixed((20,)),  # TIMEQZSS
    0x28: Fixed((16,)),  # NMI
    0x30: Count(8, 12, 4),  # SVINFO: numCh
    0x31: Count(16, 12, 12),  # DGPS: numCh
    0x32: Count(12, 12, 8),  # SBAS: cnt
    0x34: Count(8, 6, 5),  # ORB: numSv
    0x35: Count(8, 12, 5),  # SAT: numSvs
    0x36: Fixed((64,)),  # COV
    0x39: Count(8, 2, 6),  # GEOFENCE: numFences
    0x3B: Fixed((40,)),  # SVIN
    0x3C: Fixed((40, 64)),  # RELPOSNED (before protocol 20, later)
    0x3D: Fixed((16,)),  # EELL
    0x42: Count(20, 8, 19),  # SLAS: cnt
    0x43: Count(8, 16, 5),  # SIG: numSigs
    0x60: Fixed((16,)),  # AOPSTATUS
    0x61: Fixed((4,)),  # EOE
    0x62: Fixed((52,)),  # PL
    0x63: Fixed((20,)),  # TIMENAVIC
    0x64: Fixed((40,)),  # TIMETRUSTED
}
_NAV2 = (0x01, 0x02, 0x03, 0x04, 0x07, 0x09, 0x11, 0x12, 0x17, 0x20, 0x21, 0x22, 0x23, 0x24,
         0x25, 0x26, 0x27, 0x32, 0x35, 0x36, 0x3B, 0x3D, 0x42, 0x43, 0x61, 0x63)
# (class, id) -> rule: the periodic outputs, INF text and ACK.  Any other class and id is
# noise, a real frame of it too: CFG, LOG, MGA, AID, UPD and SEC replies come only to a host
# that polls or sends them (mowerd does neither); ESF-MEAS/RAW (sensor fusion, not on this
# machine) have lengths only a checksum could tell.
UBX_RULES: dict[tuple[int, int], UbxRule] = {
    **{(0x01, i): rule for i, rule in _NAV.items()},
    **{(0x29, i): _NAV[i] for i in _NAV2},
    (0x02, 0x13): Count(8, 4, 4),  # RXM-SFRBX: numWords
    (0x02, 0x14): Count(44, 24, 34),  # RXM-MEASX: numSv
    (0x02, 0x15): Count(16, 32, 11),  # RXM-RAWX: numMeas
    (0x02, 0x32): Fixed((8,)),  # RXM-RTCM
    (0x02, 0x33): Fixed((8,)),  # RXM-SPARTN
    (0x02, 0x34): Fixed((12,)),  # RXM-COR
    **{(0x04, i): Text(1024) for i in range(5)},  # INF-ERROR WARNING NOTICE TEST DEBUG
    (0x05, 0x00): Fixed((2,)),  # ACK-NAK
    (0x05, 0x01): Fixed((2,)),  # ACK-ACK
    (0x0A, 0x04): Repeat(40, 30, 40 + 30 * 16),  # MON-VER: extension strings
    (0x0A, 0x09): Fixed((60,)),  # MON-HW
    (0x0A, 0x0B): Fixed((28,)),  # MON-HW2
    (0x0A, 0x28): Fixed((8,)),  # MON-GNSS
    (0x0A, 0x31): Count(4, 272, 1),  # MON-SPAN: numRfBlocks
    (0x0A, 0x36): Count(8, 40, 1),  # MON-COMMS: nPorts
    (0x0A, 0x37): Count(22, 6, 1),  # MON-HW3: nPins
    (0x0A, 0x38): Count(4, 24, 1),  # MON-RF: nBlocks
    (0x0A, 0x39): Fixed((24,)),  # MON-SYS
    (0x0D, 0x01): Fixed((16,)),  # TIM-TP
    (0x0D, 0x03): Fixed((28,)),  # TIM-TM2
    (0x0D, 0x04): Fixed((28,)),  # TIM-SVIN
    (0x0D, 0x06): Fixed((20,)),  # TIM-VRFY
    (0x0D, 0x12): Fixed((56,)),  # TIM-TOS
    (0x10, 0x10): Count(16, 4, 15),  # ESF-STATUS: numSens
    (0x10, 0x14): Fixed((16,)),  # ESF-ALG
    (0x10, 0x15): Fixed((36,)),  # ESF-INS
    (0x28, 0x00): Fixed((72,)),  # HNR-PVT
    (0x28, 0x01): Fixed((32,)),  # HNR-ATT
    (0x28, 0x02): Fixed((36,)),  # HNR-INS
}
UBX_CLASSES = frozenset(cls for cls, _ in UBX_RULES)


def rtcm_bounds(rule: RtcmRule) -> tuple[int, int]:
    """The least and largest payload length in bytes that ``rule`` allows, at most the 1023
    bytes a frame can hold."""
    if isinstance(rule, Fixed):
        least, most = min(rule.lengths), max(rule.lengths)
    elif isinstance(rule, Counted):
        count = rule.width if rule.popcount else (1 << rule.width) - 1
        least, most = -(-rule.head_bits // 8), -(-(rule.head_bits + count * rule.per_bits) // 8)
    elif isinstance(rule, Strings):
        least = sum(rule.steps) + rule.steps.count(0)
        most = least + rule.steps.count(0) * rule.most_each
    else:  # MSM: at most 64 cells, the most bits with 64 satellites of one signal
        least, most = -(-169 // 8), -(-(169 + 64 + 64 * rule.sat_bits + 64 * rule.cell_bits) // 8)
    return least, min(most, RTCM_MAX_PAYLOAD)


def ubx_lengths(rule: UbxRule) -> list[int]:
    """Every payload length ``rule`` allows."""
    if isinstance(rule, Fixed):
        return sorted(rule.lengths)
    if isinstance(rule, Count):
        return [rule.base + rule.per * n for n in range(256)]
    if isinstance(rule, Repeat):
        return list(range(rule.base, rule.most + 1, rule.per))
    return list(range(rule.most + 1))


# ------------------------------------------------------------------ checks past the header

_TEXT = re.compile(rb"[\x09\x0a\x0d\x20-\x7e]*+")
_PADDED_TEXT = re.compile(rb"[\x00\x20-\x7e]*+")
_M64, _M32 = (1 << 64) - 1, (1 << 32) - 1


def rtcm_structure(rule: RtcmRule, buf: bytes, p: int, length: int, end: int) -> bool | None:
    """Whether the payload ``buf[p:p + length]`` has the length ``rule`` implies (a header
    regex passed it: ``length`` is within the rule's bounds); None: ``buf`` ends (at ``end``)
    before the bytes that tell."""
    if isinstance(rule, Msm):
        # bits 73-136 satellite mask, 137-168 signal mask, then the cell mask; bytes 9-29 as
        # one integer (bits 72-239), zero past the payload
        n = min(length, 30)
        if p + n > end:
            return None
        v = int.from_bytes(buf[p + 9:p + n], "big") << 8 * (30 - n)
        sats, signals = (v >> 103 & _M64).bit_count(), (v >> 71 & _M32).bit_count()
        cells = sats * signals
        if cells > 64 or 169 + cells > 8 * length:
            return False
        cell_mask = (v >> (71 - cells)) & ((1 << cells) - 1)
        bits = 169 + cells + sats * rule.sat_bits + cell_mask.bit_count() * rule.cell_bits
        return -(-bits // 8) == length
    if isinstance(rule, Counted):
        lo, hi = p + rule.at // 8, p + (rule.at + rule.width + 7) // 8
        if hi > end:
            return None
        count = int.from_bytes(buf[lo:hi], "big") >> (8 * (hi - lo) - rule.at % 8 - rule.width) \
            & ((1 << rule.width) - 1)
        if rule.popcount:
            count = count.bit_count()
        return -(-(rule.head_bits + count * rule.per_bits) // 8) == length
    if isinstance(rule, Strings):
        at = 0
        for step in rule.steps:
            if step:
                at += step
                continue
            if at >= length:
                return False
            if p + at >= end:
                return None
            count = buf[p + at]
            if count > rule.most_each:
                return False
            at += 1 + count
        return at == length
    return True  # Fixed: the regex checked the length


def ubx_structure(rule: UbxRule, buf: bytes, q: int, length: int, end: int) -> bool | None:
    """Whether the payload ``buf[q:q + length]`` fits ``rule`` beyond its length (which the
    header regex checked); None: ``buf`` ends (at ``end``) before the bytes that tell."""
    if isinstance(rule, Count):
        at = q + rule.at
        if at >= end:
            return None
        return rule.base + rule.per * buf[at] == length
    if isinstance(rule, Text | Repeat):
        if q + length > end:
            return None
        pattern = _TEXT if isinstance(rule, Text) else _PADDED_TEXT
        return pattern.fullmatch(buf, q, q + length) is not None
    return True  # Fixed: the regex checked the length


# ------------------------------------------------------------------ the C scanner's tables

_RTCM_KIND = {Fixed: 1, Counted: 2, Strings: 3, Msm: 4}
_UBX_KIND = {Fixed: 1, Count: 2, Repeat: 3, Text: 4}
RTCM_ROW, UBX_ROW = 16, 8  # int32 per row, as drivers/gnss/_binscan.c reads them


def _row(values: list[int], size: int) -> list[int]:
    if len(values) > size:
        raise ValueError(f"a rule row of {len(values)} > {size} values")
    return values + [0] * (size - len(values))


def binscan_tables() -> tuple[bytes, bytes]:
    """RTCM_RULES and UBX_RULES as the int32 rows ``_binscan.configure`` takes: RTCM
    ``number, kind, least, most, params`` (the bounds of :func:`rtcm_bounds`); UBX
    ``class << 8 | id, kind, params`` (Fixed: how many lengths, then the lengths)."""
    rtcm: list[int] = []
    for number, rule in sorted(RTCM_RULES.items()):
        least, most = rtcm_bounds(rule)
        if isinstance(rule, Counted):
            params = [rule.head_bits, rule.per_bits, rule.at, rule.width, int(rule.popcount)]
        elif isinstance(rule, Strings):
            params = [rule.most_each, len(rule.steps), *rule.steps]
        elif isinstance(rule, Msm):
            params = [rule.sat_bits, rule.cell_bits]
        else:
            params = []
        rtcm += _row([number, _RTCM_KIND[type(rule)], least, most, *params], RTCM_ROW)
    ubx: list[int] = []
    for (cls, mid), urule in sorted(UBX_RULES.items()):
        uparams = [len(urule.lengths), *urule.lengths] if isinstance(urule, Fixed) else list(urule)
        ubx += _row([cls << 8 | mid, _UBX_KIND[type(urule)], *uparams], UBX_ROW)
    return array("i", rtcm).tobytes(), array("i", ubx).tobytes()
