"""The dome controller interface and its serial driver.

:class:`Controller` is what the capture code talks to. :class:`SerialController`
implements it over a serial line (pyserial) with the protocol of
:mod:`pipeline.capture.protocol`: it numbers every command, waits for the
reply with the same sequence number, ignores stale or duplicate replies,
resends on timeout or on a damaged frame (a bounded number of times), waits
out ``BUSY`` (for a bounded time) and raises :class:`ControllerError` (a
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
    FrameErrorKind,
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
        (the controller reported a damaged request), ``"damaged reply"``,
        ``"busy 12 ms"``.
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
        Seconds to wait for the reply to one frame.
    timeouts
        Per-command overrides of ``timeout``, by :class:`Command` or name.
    retries
        Most frames sent per command for timeouts and damaged frames
        (the first try included), at least 1.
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
        retries: int = 3,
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
        last = ""  # what made the latest try fail
        last_nak: Nak | None = None
        while True:
            record.tries += 1
            self._io(record, text, name, self._serial.write, frame)
            kind, value = self._await_reply(seq, command, time.monotonic() + timeout, record, text)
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
                    continue
                if not _damaged(nak.error):
                    record.outcome = f"nak: {nak.text}"
                    raise ControllerError(
                        f"controller: {text} failed: {nak.text}", name, nak.error, nak.detail
                    )
                record.events.append(nak.text)
                last, last_nak = "nak", nak
            elif kind == "damaged":
                record.events.append("damaged reply")
                last = "damaged"
            else:
                record.events.append("timeout")
                last = "timeout"
            failures += 1
            if failures >= self.retries:
                break
        record.outcome = "no reply"
        if last == "timeout":
            raise ControllerError(
                f"controller: no reply to {name} after {record.tries} tries "
                f"(timeout {timeout:g} s)",
                name,
            )
        if last == "damaged":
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
        """Wait for the reply to ``seq``: ("ack", data), ("nak", Nak), ("damaged", None)
        or ("timeout", None)."""
        parser = self._parser
        while True:
            while self._backlog:
                frame = self._backlog.popleft()
                outcome = self._match(frame, seq, command, record)
                if outcome is not None:
                    return outcome
            for err in parser.take_errors():
                if err.kind is FrameErrorKind.BAD_CRC and err.seq == seq:
                    return "damaged", None
            if time.monotonic() >= deadline:
                return "timeout", None
            data = self._read(record, text, command.name)
            if data:
                self._backlog.extend(parser.feed(data))

    def _match(self, frame: Frame, seq: int, command: Command, record: Exchange):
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
