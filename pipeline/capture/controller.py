"""The dome controller interface and its serial driver.

:class:`Controller` is what the capture code talks to. :class:`SerialController`
implements it over a serial line (pyserial) with the protocol of
:mod:`pipeline.capture.protocol`: it numbers every command, waits for the
reply with the same sequence number, ignores stale or duplicate replies,
resends the same frame (same sequence number, so the controller executes it
at most once) on a timeout, with the wait backing off, and at once on a
damaged or stalled frame, a bounded number of times; it waits out ``BUSY``
(for a bounded time) and raises :class:`ControllerError` (a
:class:`~pipeline.core.errors.DeviceError`) naming the command otherwise.
Every exchange is recorded in :attr:`SerialController.log` for the capture
manifest.

The same driver drives the real controller and
:class:`~pipeline.capture.sim_controller.SimulatedDomeController` (through a
pseudo-terminal): only the port name differs.
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from pipeline.core.errors import DeviceError

from .protocol import (
    ALL_LEDS,
    Command,
    DeviceInfo,
    DeviceStatus,
    ErrorCode,
    FaultReport,
    Frame,
    FrameParser,
    Nak,
    PayloadError,
    ReplyCode,
    TriggerInfo,
    cameras_to_mask,
    decode_ack,
    decode_faults,
    decode_nak,
    describe_request,
    encode_frame,
    pack_request,
)

__all__ = ["Controller", "ControllerError", "Exchange", "SerialController"]

_log = logging.getLogger(__name__)


class ControllerError(DeviceError):
    """The controller failed a command, or stopped answering.

    Attributes
    ----------
    command
        Name of the command (``"LIGHT_ON"``, ...).
    error
        The controller's :class:`~pipeline.capture.protocol.ErrorCode` (or raw
        error byte) when it refused the command; ``None`` for timeouts, lost
        connections and malformed replies.
    detail
        The ``NAK`` detail field (LED index of ``LAMP_FAILED``, ...), or 0.
    """

    def __init__(self, message: str, command: str, error: int | None = None, detail: int = 0):
        super().__init__(message)
        self.command = command
        self.error = error
        self.detail = detail


class Controller(abc.ABC):
    """Interface of a dome controller (lights, exposures, camera trigger).

    Methods raise :class:`~pipeline.core.errors.DeviceError` when the device
    refuses or fails a command. Use as a context manager to close it.
    """

    @abc.abstractmethod
    def identify(self) -> DeviceInfo:
        """Device id, firmware version, LED and camera counts."""

    @abc.abstractmethod
    def light_on(self, led: int) -> None:
        """Switch LED ``led`` on (others keep their state)."""

    @abc.abstractmethod
    def light_off(self, led: int | None = None) -> None:
        """Switch LED ``led`` off, or every LED when ``led`` is ``None``."""

    @abc.abstractmethod
    def set_exposure(self, cameras: Iterable[int], microseconds: int) -> None:
        """Set the exposure time of a camera set, in microseconds."""

    @abc.abstractmethod
    def trigger(self, cameras: Iterable[int]) -> TriggerInfo:
        """Trigger a camera set simultaneously; return the trigger id and timestamp."""

    @abc.abstractmethod
    def status(self) -> DeviceStatus:
        """Uptime, fault flags and the LEDs that are on."""

    @abc.abstractmethod
    def faults(self) -> tuple[FaultReport, ...]:
        """Latched fault reports (failed lamps, cameras)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device; further commands raise. Idempotent."""

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


@dataclass
class Exchange:
    """Record of one command and its outcome (see :attr:`SerialController.log`).

    Attributes
    ----------
    seq
        Sequence number used (retries reuse it).
    command
        Command name.
    request
        Command with its arguments, as text (``"LIGHT_ON 17"``).
    started
        Wall-clock start, seconds since the epoch.
    elapsed_s
        Time until the outcome.
    tries
        Frames sent (1 when no retry was needed; ``BUSY`` resends count too).
    events
        What went wrong on the way, in order: ``"timeout"``, ``"bad CRC"``
        (the controller reported a damaged request; also ``"bad version"``,
        ``"oversize"``), ``"damaged reply"`` (a frame failed its check),
        ``"incomplete reply"`` (a frame stopped arriving half way),
        ``"busy 12 ms"``.
    resent
        Why each resend was made, one entry per frame after the first
        (``len(resent) == tries - 1``): the event that caused it, with
        ``"busy"`` for every ``BUSY`` wait.
    waits
        The reply timeout of each try, seconds (it backs off after timeouts).
    ignored_frames
        Stale or duplicate frames skipped while waiting.
    outcome
        ``"ok"``, ``"nak: <error>"``, ``"no reply"``, ``"connection lost"``,
        ``"bad reply"`` or ``"closed"``.
    reply
        Decoded reply data as a dict, when there was any.
    """

    seq: int
    command: str
    request: str
    started: float
    elapsed_s: float = 0.0
    tries: int = 0
    events: list[str] = field(default_factory=list)
    resent: list[str] = field(default_factory=list)
    waits: list[float] = field(default_factory=list)
    ignored_frames: int = 0
    outcome: str = ""
    reply: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready copy."""
        return asdict(self)


_Outcome = tuple[str, Any]


class SerialController(Controller):
    """Driver of the dome controller over a serial line.

    Opening it performs an ``IDENTIFY`` handshake (which also tells the
    controller that a new session starts, see the protocol page) and keeps
    the answer in :attr:`info`.

    Parameters
    ----------
    port
        Device name or pyserial URL (``"/dev/ttyUSB0"``, the path of a
        simulated controller's pseudo-terminal), or an already constructed
        ``serial.SerialBase`` (its read timeout is set to ``poll_s``; the
        driver owns and closes it).
    baudrate
        Line speed (ignored by pseudo-terminals).
    timeout
        Seconds to wait for the reply to the first frame of a command.
    timeouts
        Per-command overrides of ``timeout``, by :class:`Command` or name.
    retries
        Most frames sent per command for timeouts and damaged frames
        (the first try included), at least 1. At 5 % of the frames damaged
        in each direction about one exchange in ten fails, so the default 8
        leaves a command failing about once in 10^8.
    backoff
        Factor by which the wait grows after each timeout of one command
        (1 for a fixed wait), at least 1.
    max_backoff
        Longest wait, as a multiple of the command's timeout, at least 1.
    frame_gap
        Longest silence inside a reply frame: a frame that stops arriving
        for this long lost bytes on the way, and is dropped and the command
        resent without waiting for the timeout. It must exceed the gaps a
        serial adapter puts between the chunks of one frame (a USB adapter's
        latency timer is typically 16 ms).
    busy_timeout
        Longest total time one command waits out ``BUSY`` replies.
    log_size
        Exchanges kept in :attr:`log` (oldest dropped first).
    poll_s
        Read granularity: how often a wait checks its deadline.

    Raises
    ------
    ControllerError
        When the port cannot be opened or the handshake fails.
    """

    def __init__(
        self,
        port: Any,
        *,
        baudrate: int = 115200,
        timeout: float = 0.5,
        timeouts: Mapping[Command | str, float] | None = None,
        retries: int = 8,
        backoff: float = 2.0,
        max_backoff: float = 4.0,
        frame_gap: float = 0.05,
        busy_timeout: float = 3.0,
        log_size: int = 10_000,
        poll_s: float = 0.01,
    ):
        if timeout <= 0:
            raise ValueError(f"timeout must be positive, got {timeout}")
        if retries < 1:
            raise ValueError(f"retries must be at least 1, got {retries}")
        if busy_timeout < 0:
            raise ValueError(f"busy_timeout must be >= 0, got {busy_timeout}")
        if not backoff >= 1:
            raise ValueError(f"backoff must be >= 1, got {backoff}")
        if not max_backoff >= 1:
            raise ValueError(f"max_backoff must be >= 1, got {max_backoff}")
        if not frame_gap > 0:
            raise ValueError(f"frame_gap must be positive, got {frame_gap}")
        self.timeout = float(timeout)
        self.timeouts: dict[Command, float] = {}
        for key, value in (timeouts or {}).items():
            try:
                cmd = Command[key] if isinstance(key, str) else Command(key)
            except (KeyError, ValueError):
                raise ValueError(f"timeouts: unknown command {key!r}") from None
            if value <= 0:
                raise ValueError(f"timeout for {cmd.name} must be positive, got {value}")
            self.timeouts[cmd] = float(value)
        self.retries = int(retries)
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.frame_gap = float(frame_gap)
        self.busy_timeout = float(busy_timeout)
        self.log: deque[Exchange] = deque(maxlen=log_size)
        self._poll_s = float(poll_s)
        self._parser = FrameParser()
        self._backlog: deque[Frame] = deque()
        self._seq = 0
        self._lock = threading.RLock()
        self._closed = False
        self._lost: str | None = None
        self._serial = self._open(port, baudrate)
        self.port = getattr(self._serial, "port", None) or str(port)
        try:
            self.info: DeviceInfo = self.identify()
        except BaseException:
            self.close()
            raise

    def _open(self, port: Any, baudrate: int):
        import serial  # pyserial; imported here so that the protocol needs no I/O library

        if isinstance(port, serial.SerialBase):
            port.timeout = self._poll_s
            ser = port
        else:
            try:
                ser = serial.serial_for_url(
                    str(port), baudrate=baudrate, timeout=self._poll_s, write_timeout=5.0
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise ControllerError(f"controller: cannot open {port}: {exc}", "open") from exc
        try:
            ser.reset_input_buffer()  # nothing left over from before this session
        except (serial.SerialException, OSError):
            pass  # a dead port shows itself at the handshake
        return ser

    # ----------------------------------------------------------------------------------------
    # Public commands

    def identify(self) -> DeviceInfo:
        """Ask the controller who it is.

        Returns
        -------
        DeviceInfo
            Device id, firmware version, LED and camera counts.
        """
        return self._command(Command.IDENTIFY, (), DeviceInfo.from_bytes)

    def light_on(self, led: int) -> None:
        """Switch one LED on.

        Raises
        ------
        ControllerError
            ``LAMP_FAILED`` (the lamp does not light; it is then reported by
            :meth:`faults`), ``BAD_ARGUMENT`` (no such LED), or no reply.
        """
        self._command(Command.LIGHT_ON, (_led_index(led),), _no_data)

    def light_off(self, led: int | None = None) -> None:
        """Switch one LED off, or all of them when ``led`` is ``None``."""
        value = ALL_LEDS if led is None else _led_index(led)
        self._command(Command.LIGHT_OFF, (value,), _no_data)

    def set_exposure(self, cameras: Iterable[int], microseconds: int) -> None:
        """Set the exposure of every camera in ``cameras`` to ``microseconds``."""
        if isinstance(microseconds, bool) or not isinstance(microseconds, int):
            raise ValueError(f"exposure {microseconds!r} is not an integer number of µs")
        if not 1 <= microseconds <= 0xFFFFFFFF:
            raise ValueError(f"exposure {microseconds} µs is not in 1..{0xFFFFFFFF}")
        self._command(Command.SET_EXPOSURE, (cameras_to_mask(cameras), microseconds), _no_data)

    def trigger(self, cameras: Iterable[int]) -> TriggerInfo:
        """Trigger ``cameras`` together.

        Returns
        -------
        TriggerInfo
            The controller's trigger id and its timestamp (µs of uptime).
        """
        return self._command(Command.TRIGGER, (cameras_to_mask(cameras),), TriggerInfo.from_bytes)

    def status(self) -> DeviceStatus:
        """Uptime, fault flags, damaged-frame count and the LEDs that are on."""
        return self._command(Command.STATUS, (), DeviceStatus.from_bytes)

    def faults(self) -> tuple[FaultReport, ...]:
        """Latched faults, oldest first."""
        return self._command(Command.FAULTS, (), decode_faults)

    def close(self) -> None:
        """Close the port. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._serial.close()
            except Exception as exc:  # closing a dead port must not hide the real error
                _log.debug("closing %s: %s", getattr(self, "port", "?"), exc)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    @property
    def parser(self) -> FrameParser:
        """The reply parser (its counters tell how dirty the line is)."""
        return self._parser

    def timeout_for(self, command: Command) -> float:
        """Reply timeout used for ``command``."""
        return self.timeouts.get(Command(command), self.timeout)

    # ----------------------------------------------------------------------------------------
    # Exchange machinery

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (seq + 1) & 0xFF
        return seq

    def _command(self, command: Command, values: tuple[int, ...], decode):
        with self._lock:
            text = describe_request(command, values)
            seq = self._next_seq()
            record = Exchange(seq, command.name, text, time.time())
            self.log.append(record)
            t0 = time.monotonic()
            try:
                data = self._exchange(command, values, text, seq, record)
                try:
                    result = decode(data)
                except PayloadError as exc:
                    record.outcome = "bad reply"
                    raise ControllerError(
                        f"controller: malformed reply to {text}: {exc}", command.name
                    ) from None
                record.outcome = "ok"
                if result is not None:
                    record.reply = _as_dict(result)
                return result
            finally:
                record.elapsed_s = time.monotonic() - t0
                _log.debug("%s seq %d: %s after %d tries", text, seq, record.outcome, record.tries)

    def _exchange(self, command, values, text, seq, record) -> bytes:
        name = command.name
        if self._closed:
            record.outcome = "closed"
            raise ControllerError(f"controller: {text} failed: controller is closed", name)
        if self._lost is not None:
            record.outcome = "connection lost"
            raise ControllerError(
                f"controller: {text} failed: connection lost earlier ({self._lost})", name
            )
        frame = encode_frame(seq, command, pack_request(command, *values))
        timeout = self.timeout_for(command)
        busy_deadline = time.monotonic() + self.busy_timeout
        failures = 0  # tries spent on timeouts and damaged frames
        timeouts = 0  # of them, timeouts: each makes the next wait longer
        last = ""  # what made the latest try fail
        last_nak: Nak | None = None
        while True:
            record.tries += 1
            # Resynchronize: a pending half frame or damage report started before this
            # frame was sent; were it a late reply to an earlier try, the replay this
            # resend gets stands in for it.
            self._parser.reset()
            self._parser.take_errors()
            self._io(record, text, name, self._serial.write, frame)
            wait = timeout * min(self.backoff**timeouts, self.max_backoff)
            record.waits.append(wait)
            kind, value = self._await_reply(seq, command, time.monotonic() + wait, record, text)
            if kind == "ack":
                return value
            if kind == "nak":
                nak = value
                if nak.error == ErrorCode.BUSY:
                    wait = max(nak.detail, 1) / 1000.0
                    record.events.append(f"busy {nak.detail} ms")
                    if time.monotonic() + wait > busy_deadline:
                        record.outcome = "nak: busy"
                        raise ControllerError(
                            f"controller: {text} failed: busy for more than "
                            f"{self.busy_timeout:g} s",
                            name,
                            nak.error,
                            nak.detail,
                        )
                    time.sleep(wait)
                    record.resent.append("busy")
                    continue
                if not _damaged(nak.error):
                    record.outcome = f"nak: {nak.text}"
                    raise ControllerError(
                        f"controller: {text} failed: {nak.text}", name, nak.error, nak.detail
                    )
                event = nak.text
                last, last_nak = "nak", nak
            elif kind == "damaged":
                event = last = "damaged reply"
            elif kind == "incomplete":
                event = last = "incomplete reply"
            else:
                event = last = "timeout"
                timeouts += 1
            record.events.append(event)
            failures += 1
            if failures >= self.retries:
                break
            record.resent.append(event)
        record.outcome = "no reply"
        if last == "timeout":
            raise ControllerError(
                f"controller: no reply to {name} after {record.tries} tries "
                f"(timeout {timeout:g} s)",
                name,
            )
        if last in ("damaged reply", "incomplete reply"):
            raise ControllerError(
                f"controller: no intact reply to {name} after {record.tries} tries "
                f"(damaged replies, timeout {timeout:g} s)",
                name,
            )
        assert last_nak is not None
        raise ControllerError(
            f"controller: {text} failed after {record.tries} tries: "
            f"the controller kept receiving damaged frames (last: {last_nak.text})",
            name,
            last_nak.error,
            last_nak.detail,
        )

    def _io(self, record: Exchange, text: str, name: str, fn, *args):
        import serial

        try:
            return fn(*args)
        except (serial.SerialException, OSError) as exc:
            self._lost = str(exc) or type(exc).__name__
            record.outcome = "connection lost"
            raise ControllerError(
                f"controller: {text} failed: connection lost ({self._lost})", name
            ) from exc

    def _read(self, record: Exchange, text: str, name: str) -> bytes:
        ser = self._serial
        data = self._io(record, text, name, ser.read, 1)
        if data:
            waiting = self._io(record, text, name, lambda: ser.in_waiting)
            if waiting:
                data += self._io(record, text, name, ser.read, waiting)
        return data

    def _await_reply(
        self, seq: int, command: Command, deadline: float, record: Exchange, text: str
    ) -> _Outcome:
        """Wait for the reply to ``seq``: ("ack", data), ("nak", Nak), ("damaged", None),
        ("incomplete", None) or ("timeout", None).

        A damaged frame whose SEQ (as received) is ``seq`` is taken for the
        reply, and so is a partial frame with that SEQ that stops arriving for
        ``frame_gap``: the frame is resent at once rather than after the
        timeout (harmless even when wrong: the controller replays a reply it
        already sent). Damaged frames with another SEQ are line noise, stale
        frames or a reply whose SEQ byte was hit; they are skipped, and the
        last of these is recovered by the timeout.
        """
        parser = self._parser
        last_byte = None  # when the latest bytes of this wait arrived
        while True:
            while self._backlog:
                frame = self._backlog.popleft()
                outcome = self._match(frame, seq, command, record)
                if outcome is not None:
                    return outcome
            errors = parser.take_errors()
            if any(err.seq == seq for err in errors):
                return "damaged", None
            now = time.monotonic()
            if parser.partial_seq == seq and last_byte is not None \
                    and now - last_byte >= self.frame_gap:
                # The rest of this frame is not coming (bytes were lost on the line):
                # drop it now rather than wait for the next SOF or the timeout.
                parser.reset()
                return "incomplete", None
            if now >= deadline:
                return "timeout", None
            data = self._read(record, text, command.name)
            if data:
                last_byte = time.monotonic()
                self._backlog.extend(parser.feed(data))

    def _match(self, frame: Frame, seq: int, command: Command, record: Exchange):
        if frame.seq != seq and frame.code == ReplyCode.NAK:
            # The controller NAKs a damaged request with SEQ as it read it, which may
            # be the damaged byte: it is still the report on the frame just sent.
            try:
                nak = decode_nak(frame.payload)
            except PayloadError:
                nak = None
            if nak is not None and _damaged(nak.error):
                return "nak", nak
        if frame.seq != seq or frame.code not in (ReplyCode.ACK, ReplyCode.NAK):
            record.ignored_frames += 1
            _log.debug(
                "ignored frame seq %d code 0x%02x (waiting for %d)", frame.seq, frame.code, seq
            )
            return None
        try:
            if frame.code == ReplyCode.ACK:
                cmd, data = decode_ack(frame.payload)
                if cmd == command:
                    return "ack", data
            else:
                nak = decode_nak(frame.payload)
                # A damaged request is NAKed with the code as the controller read it.
                if nak.command == command or _damaged(nak.error):
                    return "nak", nak
        except PayloadError:
            pass
        record.ignored_frames += 1
        return None


def _damaged(error: int) -> bool:
    try:
        return ErrorCode(error).damaged_frame
    except ValueError:
        return False


def _led_index(led: int) -> int:
    if isinstance(led, bool) or not isinstance(led, int) or not 0 <= led < ALL_LEDS:
        raise ValueError(f"LED index {led!r} is not an integer in 0..{ALL_LEDS - 1}")
    return led


def _no_data(data: bytes) -> None:
    if data:
        raise PayloadError(f"expected no reply data, got {len(data)} bytes")


def _as_dict(result: Any) -> dict[str, Any]:
    if isinstance(result, tuple):
        return {"faults": [asdict(r) for r in result]}
    out = asdict(result)
    for key, value in out.items():
        if isinstance(value, int) and not isinstance(value, bool):
            out[key] = int(value)  # IntFlag -> int, for JSON
        elif isinstance(value, tuple):
            out[key] = list(value)
    return out
