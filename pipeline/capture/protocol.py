"""Framed binary protocol of the dome controller's serial line.

Pure code, no I/O: frame encoding, an incremental frame parser, command and
reply payload codecs. The driver (:mod:`pipeline.capture.controller`) and the
simulated controller (:mod:`pipeline.capture.sim_controller`) both build on
it. The normative description is ``docs/controller-protocol.md``; in brief:

Frame (all integers little-endian)::

    SOF | VER | SEQ | CODE | LEN (u16) | PAYLOAD (LEN bytes) | CRC (u16)
    0x7E  0x01  u8    u8

* ``CRC`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected,
  no final XOR) over ``VER .. PAYLOAD`` (the unstuffed bytes after SOF).
* Everything after SOF is *byte-stuffed*: ``0x7E`` is sent as ``0x7D 0x5E``
  and ``0x7D`` as ``0x7D 0x5D``. A raw ``0x7E`` therefore only ever starts a
  frame, and a receiver resynchronizes at the next raw ``0x7E`` whatever
  garbage came before it.
* ``LEN`` is at most :data:`MAX_PAYLOAD`; longer frames are dropped.

The host sends a command (``CODE`` = a :class:`Command`) with a fresh
sequence number; the controller answers with ``ACK`` or ``NAK`` carrying the
same sequence number. A retransmission reuses the sequence number, so the
controller can recognise it and replay its reply without executing the
command twice.
"""

from __future__ import annotations

import binascii
import enum
import struct
from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

__all__ = [
    "ALL_LEDS",
    "CRC_LEN",
    "ESC",
    "ESC_XOR",
    "HEADER_LEN",
    "MAX_CAMERAS",
    "MAX_EXPOSURE_US",
    "MAX_FAULTS_PER_REPLY",
    "MAX_LIGHTS_IN_STATUS",
    "MAX_PAYLOAD",
    "SOF",
    "VERSION",
    "Command",
    "DeviceInfo",
    "DeviceStatus",
    "ErrorCode",
    "FaultFlag",
    "FaultKind",
    "FaultReport",
    "Frame",
    "FrameErrorKind",
    "FrameParser",
    "Nak",
    "ParseError",
    "PayloadError",
    "ReplyCode",
    "TriggerInfo",
    "cameras_to_mask",
    "crc16_ccitt_false",
    "decode_ack",
    "decode_faults",
    "decode_nak",
    "describe_cameras",
    "describe_request",
    "encode_ack",
    "encode_faults",
    "encode_frame",
    "encode_nak",
    "error_text",
    "mask_to_cameras",
    "pack_request",
    "unpack_request",
]

SOF = 0x7E
"""Start-of-frame byte; never appears raw inside a frame."""
ESC = 0x7D
"""Escape byte: the next byte is XOR-ed with :data:`ESC_XOR`."""
ESC_XOR = 0x20
VERSION = 1
"""Protocol version carried in every frame."""
HEADER_LEN = 5
"""Unstuffed header bytes after SOF: VER, SEQ, CODE, LEN (u16)."""
CRC_LEN = 2
MAX_PAYLOAD = 2048
"""Largest payload either side sends or accepts, in bytes."""
ALL_LEDS = 0xFFFF
"""LED index meaning "every LED" in ``LIGHT_OFF``."""
MAX_CAMERAS = 32
"""Camera sets are u32 bitmasks: bit ``i`` selects camera ``i``."""
MAX_EXPOSURE_US = 0xFFFFFFFF
"""Largest exposure that fits the wire format (a device may accept less)."""
MAX_LIGHTS_IN_STATUS = 1000
"""Most LED indices a ``STATUS`` reply lists (protocol v1 limit)."""
MAX_FAULTS_PER_REPLY = (MAX_PAYLOAD - 1 - 2) // 7
"""Most fault reports one ``FAULTS`` reply carries (292)."""

_SOF_BYTES = bytes([SOF])


class Command(enum.IntEnum):
    """Command codes, sent by the host."""

    IDENTIFY = 0x01
    LIGHT_ON = 0x02
    LIGHT_OFF = 0x03
    SET_EXPOSURE = 0x04
    TRIGGER = 0x05
    STATUS = 0x06
    FAULTS = 0x07


class ReplyCode(enum.IntEnum):
    """Reply codes, sent by the controller."""

    ACK = 0x80
    NAK = 0x81


class ErrorCode(enum.IntEnum):
    """Why a controller refused a command (the ``NAK`` error byte).

    The ``detail`` field of the ``NAK`` is described per code in
    ``docs/controller-protocol.md``.
    """

    BAD_CRC = 0x01
    UNKNOWN_COMMAND = 0x02
    BAD_LENGTH = 0x03
    BAD_ARGUMENT = 0x04
    LAMP_FAILED = 0x05
    CAMERA_FAILED = 0x06
    BUSY = 0x07
    BAD_VERSION = 0x08
    OVERSIZE = 0x09
    INTERNAL = 0x0A

    @property
    def text(self) -> str:
        """Human-readable phrase, as used in error messages."""
        return self.name.lower().replace("_", " ").replace("crc", "CRC")

    @property
    def damaged_frame(self) -> bool:
        """Whether the code says the request arrived damaged.

        ``BAD_VERSION`` and ``OVERSIZE`` count: the header is covered only by
        the CRC at the end of the frame, so a damaged version or length byte
        is reported before the CRC can be checked.
        """
        return self in (ErrorCode.BAD_CRC, ErrorCode.BAD_VERSION, ErrorCode.OVERSIZE)

    @property
    def retryable(self) -> bool:
        """Whether resending the same frame can succeed (damaged frame, busy)."""
        return self.damaged_frame or self is ErrorCode.BUSY


def error_text(code: int) -> str:
    """Phrase for an error byte, known or not."""
    try:
        return ErrorCode(code).text
    except ValueError:
        return f"error 0x{code:02x}"


class FaultKind(enum.IntEnum):
    """Kinds of latched fault reported by ``FAULTS``; ``index`` says which unit."""

    LAMP_FAILED = 0x01
    CAMERA_FAILED = 0x02


class FaultFlag(enum.IntFlag):
    """Summary bits in the ``STATUS`` reply."""

    NONE = 0
    LAMP_FAILED = 0x0001
    """At least one LED has failed (see ``FAULTS``)."""
    CAMERA_FAILED = 0x0002
    """At least one camera trigger line has failed (see ``FAULTS``)."""
    RX_ERRORS = 0x0004
    """The controller has received damaged frames since power-up."""
    BUSY = 0x0008
    """An exposure is in progress."""


class PayloadError(ValueError):
    """A payload does not decode; ``error`` is the code a controller NAKs with."""

    def __init__(self, message: str, error: ErrorCode = ErrorCode.BAD_LENGTH, detail: int = 0):
        super().__init__(message)
        self.error = error
        self.detail = detail


# --------------------------------------------------------------------------------------------
# CRC and frames


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data``.

    Parameters
    ----------
    data
        Bytes to check.
    crc
        Initial value (0xFFFF for CCITT-FALSE; pass a previous result to
        continue a running CRC).

    Returns
    -------
    int
        The 16-bit CRC (check value of ``b"123456789"`` is 0x29B1).
    """
    return binascii.crc_hqx(data, crc)


def _stuff(raw: bytes) -> bytes:
    return raw.replace(b"\x7d", b"\x7d\x5d").replace(b"\x7e", b"\x7d\x5e")


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    seq
        Sequence number, 0..255.
    code
        A :class:`Command` (host to controller) or :class:`ReplyCode`
        (controller to host) value; kept as a plain int so that unknown codes
        survive parsing.
    payload
        Payload bytes (unstuffed).
    version
        Protocol version of the frame.
    """

    seq: int
    code: int
    payload: bytes = b""
    version: int = VERSION

    def encode(self) -> bytes:
        """Wire bytes of this frame (see :func:`encode_frame`)."""
        return encode_frame(self.seq, self.code, self.payload, version=self.version)


def encode_frame(seq: int, code: int, payload: bytes = b"", *, version: int = VERSION) -> bytes:
    """Encode one frame for the wire.

    Parameters
    ----------
    seq
        Sequence number, 0..255.
    code
        Command or reply code, 0..255.
    payload
        At most :data:`MAX_PAYLOAD` bytes.
    version
        Protocol version byte (tests use other values to exercise rejection).

    Returns
    -------
    bytes
        ``SOF`` followed by the stuffed header, payload and CRC.

    Raises
    ------
    ValueError
        When a field is out of range.
    """
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"sequence number {seq} is not in 0..255")
    if not 0 <= code <= 0xFF:
        raise ValueError(f"code {code} is not in 0..255")
    if not 0 <= version <= 0xFF:
        raise ValueError(f"version {version} is not in 0..255")
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = struct.pack("<BBBH", version, seq, code, len(payload)) + payload
    body += struct.pack("<H", crc16_ccitt_false(body))
    return _SOF_BYTES + _stuff(body)


class FrameErrorKind(enum.Enum):
    """Why the parser dropped the bytes of a would-be frame."""

    BAD_CRC = "bad CRC"
    BAD_VERSION = "bad version"
    OVERSIZE = "oversize"
    BAD_ESCAPE = "bad escape"
    TRUNCATED = "truncated"
    """A new SOF arrived before the frame was complete."""


@dataclass(frozen=True, slots=True)
class ParseError:
    """A damaged or rejected frame seen by :class:`FrameParser`.

    ``seq``, ``code`` and ``length`` are the header fields as received (so
    possibly damaged themselves), or ``None`` when that much never arrived.
    """

    kind: FrameErrorKind
    seq: int | None = None
    code: int | None = None
    length: int | None = None


class FrameParser:
    """Incremental, resynchronizing frame parser.

    Feed it whatever bytes the line delivers, in chunks of any size; it
    returns every complete frame whose CRC checks. It never raises on
    garbage: bytes outside a frame are counted and skipped, damaged frames
    are dropped and recorded (see :meth:`take_errors`), and parsing restarts
    at every raw SOF. The buffer is bounded by the largest legal frame;
    a header announcing more than ``max_payload`` bytes is dropped at once.

    Parameters
    ----------
    max_payload
        Largest payload accepted.
    max_errors
        How many recent :class:`ParseError` records are kept until
        :meth:`take_errors` drains them (older ones are discarded, counts are
        kept in :attr:`error_counts`).

    Attributes
    ----------
    frames_ok
        Frames decoded so far.
    garbage_bytes
        Bytes seen outside any frame.
    error_counts
        ``Counter`` of :class:`FrameErrorKind` over the parser's life.
    """

    def __init__(self, max_payload: int = MAX_PAYLOAD, max_errors: int = 64):
        if not 0 <= max_payload <= 0xFFFF:
            raise ValueError(f"max_payload {max_payload} is not in 0..65535")
        self.max_payload = max_payload
        self.frames_ok = 0
        self.garbage_bytes = 0
        self.error_counts: Counter[FrameErrorKind] = Counter()
        self._errors: deque[ParseError] = deque(maxlen=max_errors)
        self._buf = bytearray()
        self._in_frame = False
        self._escape = False
        self._need = 0

    def reset(self) -> None:
        """Forget any partial frame (counters and error records are kept)."""
        self._in_frame = False
        self._escape = False
        self._buf.clear()
        self._need = 0

    @property
    def buffered(self) -> int:
        """Unstuffed bytes of the partial frame held now."""
        return len(self._buf)

    @property
    def partial_seq(self) -> int | None:
        """SEQ of the partial frame held now, as received; ``None`` when that much of
        it has not arrived (or no frame is in progress)."""
        return self._buf[1] if len(self._buf) > 1 else None

    def take_errors(self) -> list[ParseError]:
        """Return and forget the recorded parse errors, oldest first."""
        errors = list(self._errors)
        self._errors.clear()
        return errors

    def _start(self) -> None:
        self._in_frame = True
        self._escape = False
        self._buf.clear()
        self._need = 0

    def _drop(self, kind: FrameErrorKind) -> None:
        buf = self._buf
        seq = buf[1] if len(buf) > 1 else None
        code = buf[2] if len(buf) > 2 else None
        length = (buf[3] | buf[4] << 8) if len(buf) >= HEADER_LEN else None
        self._errors.append(ParseError(kind, seq, code, length))
        self.error_counts[kind] += 1
        self.reset()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Consume bytes; return the frames they complete, in order.

        Parameters
        ----------
        data
            Any number of bytes from the line.

        Returns
        -------
        list of Frame
            Frames completed by these bytes (possibly none).
        """
        data = bytes(data)
        frames: list[Frame] = []
        buf = self._buf
        i, n = 0, len(data)
        while i < n:
            if not self._in_frame:
                j = data.find(_SOF_BYTES, i)
                if j < 0:
                    self.garbage_bytes += n - i
                    break
                self.garbage_bytes += j - i
                self._start()
                i = j + 1
                continue
            b = data[i]
            i += 1
            if b == SOF:
                # A frame was cut short; SOF SOF (empty frame) is idle fill.
                if buf or self._escape:
                    self._drop(FrameErrorKind.TRUNCATED)
                self._start()
                continue
            if self._escape:
                self._escape = False
                if b not in (SOF ^ ESC_XOR, ESC ^ ESC_XOR):
                    self._drop(FrameErrorKind.BAD_ESCAPE)
                    continue
                b ^= ESC_XOR
            elif b == ESC:
                self._escape = True
                continue
            buf.append(b)
            size = len(buf)
            if size == HEADER_LEN:
                length = buf[3] | buf[4] << 8
                if buf[0] != VERSION:
                    self._drop(FrameErrorKind.BAD_VERSION)
                elif length > self.max_payload:
                    self._drop(FrameErrorKind.OVERSIZE)
                else:
                    self._need = HEADER_LEN + length + CRC_LEN
            elif size == self._need:
                crc = buf[-2] | buf[-1] << 8
                if crc16_ccitt_false(memoryview(buf)[:-CRC_LEN]) == crc:
                    frames.append(Frame(buf[1], buf[2], bytes(buf[HEADER_LEN:-CRC_LEN]), buf[0]))
                    self.frames_ok += 1
                    self.reset()
                else:
                    self._drop(FrameErrorKind.BAD_CRC)
        return frames


# --------------------------------------------------------------------------------------------
# Requests

_REQUEST_FORMATS: dict[Command, struct.Struct] = {
    Command.IDENTIFY: struct.Struct("<"),
    Command.LIGHT_ON: struct.Struct("<H"),
    Command.LIGHT_OFF: struct.Struct("<H"),
    Command.SET_EXPOSURE: struct.Struct("<II"),
    Command.TRIGGER: struct.Struct("<I"),
    Command.STATUS: struct.Struct("<"),
    Command.FAULTS: struct.Struct("<"),
}


def pack_request(command: Command, *values: int) -> bytes:
    """Payload of a command.

    Parameters
    ----------
    command
        The command.
    *values
        Its arguments, in wire order: ``LIGHT_ON`` led; ``LIGHT_OFF`` led or
        :data:`ALL_LEDS`; ``SET_EXPOSURE`` camera mask, microseconds;
        ``TRIGGER`` camera mask; none for the others.

    Returns
    -------
    bytes

    Raises
    ------
    ValueError
        When the number of values is wrong or a value does not fit its field.
    """
    fmt = _REQUEST_FORMATS[Command(command)]
    try:
        return fmt.pack(*values)
    except struct.error as exc:
        raise ValueError(f"{Command(command).name} arguments {values}: {exc}") from None


def unpack_request(command: Command, payload: bytes) -> tuple[int, ...]:
    """Arguments of a command from its payload.

    Raises
    ------
    PayloadError
        ``BAD_LENGTH`` when the payload has the wrong size.
    """
    fmt = _REQUEST_FORMATS[Command(command)]
    if len(payload) != fmt.size:
        raise PayloadError(
            f"{Command(command).name} payload is {len(payload)} bytes, expected {fmt.size}",
            ErrorCode.BAD_LENGTH,
            len(payload),
        )
    return fmt.unpack(payload)


def cameras_to_mask(cameras: Iterable[int]) -> int:
    """Bitmask of a camera set (bit ``i`` = camera ``i``).

    Raises
    ------
    ValueError
        When an index is not in 0..31 or the set is empty.
    """
    mask = 0
    for cam in cameras:
        if isinstance(cam, bool) or not isinstance(cam, int) or not 0 <= cam < MAX_CAMERAS:
            raise ValueError(f"camera index {cam!r} is not an integer in 0..{MAX_CAMERAS - 1}")
        mask |= 1 << cam
    if not mask:
        raise ValueError("empty camera set")
    return mask


def mask_to_cameras(mask: int) -> tuple[int, ...]:
    """Camera indices of a bitmask, ascending."""
    return tuple(i for i in range(MAX_CAMERAS) if mask >> i & 1)


def describe_cameras(mask: int) -> str:
    """Compact text for a camera mask: ``"0-15"``, ``"0,2,5-7"``, ``"none"``."""
    cams = mask_to_cameras(mask)
    if not cams:
        return "none"
    parts: list[str] = []
    start = prev = cams[0]
    for cam in (*cams[1:], None):
        if cam is not None and cam == prev + 1:
            prev = cam
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        if cam is not None:
            start = prev = cam
    return ",".join(parts)


def describe_request(command: Command, values: Sequence[int] = ()) -> str:
    """Short text naming a command and its arguments, for messages and logs.

    Examples: ``"LIGHT_ON 17"``, ``"LIGHT_OFF all"``,
    ``"SET_EXPOSURE cameras 0-15 82000 us"``, ``"TRIGGER cameras 0,3"``.
    """
    command = Command(command)
    name = command.name
    if command is Command.LIGHT_ON and len(values) == 1:
        return f"{name} {values[0]}"
    if command is Command.LIGHT_OFF and len(values) == 1:
        return f"{name} all" if values[0] == ALL_LEDS else f"{name} {values[0]}"
    if command is Command.SET_EXPOSURE and len(values) == 2:
        return f"{name} cameras {describe_cameras(values[0])} {values[1]} us"
    if command is Command.TRIGGER and len(values) == 1:
        return f"{name} cameras {describe_cameras(values[0])}"
    return name


# --------------------------------------------------------------------------------------------
# Replies


@dataclass(frozen=True, slots=True)
class Nak:
    """A refusal.

    Attributes
    ----------
    command
        Code of the refused command, as the controller read it.
    error
        The error byte (an :class:`ErrorCode` value when known).
    detail
        Error-specific detail (see ``docs/controller-protocol.md``): the LED
        of ``LAMP_FAILED``, the camera of ``CAMERA_FAILED``, milliseconds left
        for ``BUSY``, the argument position of ``BAD_ARGUMENT``, ...
    """

    command: int
    error: int
    detail: int = 0

    @property
    def text(self) -> str:
        """Phrase for the error."""
        return error_text(self.error)


_NAK = struct.Struct("<BBH")


def encode_ack(seq: int, command: int, data: bytes = b"") -> bytes:
    """Wire bytes of an ``ACK`` to ``command``: payload = command code + reply data."""
    return encode_frame(seq, ReplyCode.ACK, bytes([command]) + bytes(data))


def encode_nak(seq: int, command: int, error: int, detail: int = 0) -> bytes:
    """Wire bytes of a ``NAK``: payload = command code (u8), error (u8), detail (u16)."""
    return encode_frame(seq, ReplyCode.NAK, _NAK.pack(command & 0xFF, error, detail & 0xFFFF))


def decode_ack(payload: bytes) -> tuple[int, bytes]:
    """Split an ``ACK`` payload into (command code, reply data).

    Raises
    ------
    PayloadError
        When the payload is empty.
    """
    if not payload:
        raise PayloadError("empty ACK payload")
    return payload[0], bytes(payload[1:])


def decode_nak(payload: bytes) -> Nak:
    """Decode a ``NAK`` payload.

    Raises
    ------
    PayloadError
        When the payload is not 4 bytes.
    """
    if len(payload) != _NAK.size:
        raise PayloadError(f"NAK payload is {len(payload)} bytes, expected {_NAK.size}")
    return Nak(*_NAK.unpack(payload))


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """Reply data of ``IDENTIFY``.

    Wire layout: firmware major, minor, patch (3 x u8), LED count (u16),
    camera count (u8), id length (u8), device id (ASCII, at most 64 bytes).
    """

    device_id: str
    firmware: tuple[int, int, int]
    led_count: int
    camera_count: int

    _HEAD = struct.Struct("<BBBHBB")

    def to_bytes(self) -> bytes:
        """Encode as reply data."""
        ident = self.device_id.encode("ascii")
        if len(ident) > 64:
            raise ValueError("device id longer than 64 bytes")
        return (
            self._HEAD.pack(*self.firmware, self.led_count, self.camera_count, len(ident)) + ident
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> DeviceInfo:
        """Decode reply data; raises :class:`PayloadError` when malformed."""
        head = cls._HEAD
        if len(data) < head.size:
            raise PayloadError(f"IDENTIFY reply is {len(data)} bytes, expected >= {head.size}")
        major, minor, patch, leds, cams, n = head.unpack_from(data)
        if len(data) != head.size + n:
            raise PayloadError(f"IDENTIFY reply is {len(data)} bytes, expected {head.size + n}")
        try:
            ident = data[head.size :].decode("ascii")
        except UnicodeDecodeError:
            raise PayloadError("IDENTIFY reply: device id is not ASCII") from None
        return cls(ident, (major, minor, patch), leds, cams)

    @property
    def firmware_version(self) -> str:
        """Firmware version as ``"major.minor.patch"``."""
        return ".".join(map(str, self.firmware))


@dataclass(frozen=True, slots=True)
class TriggerInfo:
    """Reply data of ``TRIGGER``: trigger id (u32) and device timestamp in µs (u64)."""

    trigger_id: int
    timestamp_us: int

    _FMT = struct.Struct("<IQ")

    def to_bytes(self) -> bytes:
        """Encode as reply data."""
        return self._FMT.pack(self.trigger_id, self.timestamp_us)

    @classmethod
    def from_bytes(cls, data: bytes) -> TriggerInfo:
        """Decode reply data; raises :class:`PayloadError` when malformed."""
        if len(data) != cls._FMT.size:
            raise PayloadError(f"TRIGGER reply is {len(data)} bytes, expected {cls._FMT.size}")
        return cls(*cls._FMT.unpack(data))


@dataclass(frozen=True, slots=True)
class DeviceStatus:
    """Reply data of ``STATUS``.

    Wire layout: uptime in µs (u64), fault flags (u16, :class:`FaultFlag`),
    damaged frames received since power-up (u16, saturating), number of LEDs
    on (u16), their indices (u16 each, ascending).
    """

    uptime_us: int
    fault_flags: FaultFlag
    rx_errors: int
    lights_on: tuple[int, ...] = field(default=())

    _HEAD = struct.Struct("<QHHH")

    def to_bytes(self) -> bytes:
        """Encode as reply data."""
        lights = sorted(self.lights_on)
        if len(lights) > MAX_LIGHTS_IN_STATUS:
            raise ValueError(f"more than {MAX_LIGHTS_IN_STATUS} lights on")
        head = self._HEAD.pack(
            self.uptime_us, int(self.fault_flags), min(self.rx_errors, 0xFFFF), len(lights)
        )
        return head + struct.pack(f"<{len(lights)}H", *lights)

    @classmethod
    def from_bytes(cls, data: bytes) -> DeviceStatus:
        """Decode reply data; raises :class:`PayloadError` when malformed."""
        head = cls._HEAD
        if len(data) < head.size:
            raise PayloadError(f"STATUS reply is {len(data)} bytes, expected >= {head.size}")
        uptime, flags, rx_errors, n = head.unpack_from(data)
        if len(data) != head.size + 2 * n:
            raise PayloadError(f"STATUS reply is {len(data)} bytes, expected {head.size + 2 * n}")
        lights = struct.unpack_from(f"<{n}H", data, head.size)
        return cls(uptime, FaultFlag(flags), rx_errors, tuple(lights))


@dataclass(frozen=True, slots=True)
class FaultReport:
    """One latched fault: kind (u8), unit index (u16), first seen at uptime ms (u32)."""

    kind: int
    index: int
    uptime_ms: int = 0

    _FMT = struct.Struct("<BHI")

    @property
    def text(self) -> str:
        """Phrase such as ``"lamp failed: LED 17"``."""
        if self.kind == FaultKind.LAMP_FAILED:
            return f"lamp failed: LED {self.index}"
        if self.kind == FaultKind.CAMERA_FAILED:
            return f"camera failed: camera {self.index}"
        return f"fault 0x{self.kind:02x}: unit {self.index}"


def encode_faults(reports: Sequence[FaultReport]) -> bytes:
    """Reply data of ``FAULTS``: count (u16) then 7-byte reports."""
    if len(reports) > MAX_FAULTS_PER_REPLY:
        raise ValueError(f"more than {MAX_FAULTS_PER_REPLY} fault reports")
    fmt = FaultReport._FMT
    return struct.pack("<H", len(reports)) + b"".join(
        fmt.pack(r.kind, r.index, r.uptime_ms & 0xFFFFFFFF) for r in reports
    )


def decode_faults(data: bytes) -> tuple[FaultReport, ...]:
    """Decode ``FAULTS`` reply data; raises :class:`PayloadError` when malformed."""
    if len(data) < 2:
        raise PayloadError(f"FAULTS reply is {len(data)} bytes, expected >= 2")
    (n,) = struct.unpack_from("<H", data)
    fmt = FaultReport._FMT
    if len(data) != 2 + n * fmt.size:
        raise PayloadError(f"FAULTS reply is {len(data)} bytes, expected {2 + n * fmt.size}")
    return tuple(FaultReport(*fmt.unpack_from(data, 2 + k * fmt.size)) for k in range(n))
