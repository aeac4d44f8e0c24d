"""A simulated dome controller on a pseudo-terminal, with fault injection.

:class:`SimulatedDomeController` opens a pseudo-terminal pair, puts it in raw
mode and serves the controller protocol (:mod:`pipeline.capture.protocol`)
on the master side from a background thread. Its :attr:`~SimulatedDomeController.port`
is the slave device path, which :class:`~pipeline.capture.controller.SerialController`
opens with pyserial exactly as it opens real hardware, so the driver under
test is the driver that runs in the studio.

It models what the capture code relies on: 150 LEDs and 16 cameras by
default, per-camera exposure, a trigger that keeps the controller busy for
the longest exposure of the triggered set, latched lamp and camera faults,
and the protocol's duplicate detection (a retransmitted command is answered
from the reply cache, not executed twice).

Faults are injected two ways:

* a :class:`FaultPlan`, random but seeded (damaged frames or byte drops and
  corruption in either direction, garbage on the line, reply delays and
  latency, replies sent byte by byte, lamps and cameras that fail), for soak
  tests;
* one-shot methods for exact scenarios: :meth:`~SimulatedDomeController.drop_replies`,
  :meth:`~SimulatedDomeController.corrupt_replies`,
  :meth:`~SimulatedDomeController.delay_replies`,
  :meth:`~SimulatedDomeController.duplicate_replies`,
  :meth:`~SimulatedDomeController.ignore_requests`,
  :meth:`~SimulatedDomeController.corrupt_requests`,
  :meth:`~SimulatedDomeController.damage_requests`,
  :meth:`~SimulatedDomeController.damage_replies`,
  :meth:`~SimulatedDomeController.send_garbage`,
  :meth:`~SimulatedDomeController.busy`,
  :meth:`~SimulatedDomeController.fail_lamp`,
  :meth:`~SimulatedDomeController.fail_camera`,
  :meth:`~SimulatedDomeController.disconnect` (go silent or hang up, optionally
  in the middle of a frame).
"""

from __future__ import annotations

import heapq
import logging
import math
import os
import random
import select
import struct
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from .protocol import (
    ALL_LEDS,
    MAX_CAMERAS,
    MAX_FAULTS_PER_REPLY,
    MAX_LIGHTS_IN_STATUS,
    SOF,
    VERSION,
    Command,
    DeviceInfo,
    DeviceStatus,
    ErrorCode,
    FaultFlag,
    FaultKind,
    FaultReport,
    Frame,
    FrameErrorKind,
    FrameParser,
    PayloadError,
    ReplyCode,
    TriggerInfo,
    crc16_ccitt_false,
    encode_faults,
    mask_to_cameras,
    unpack_request,
)

__all__ = ["FaultPlan", "SimStats", "SimulatedDomeController", "TriggerEvent"]

_log = logging.getLogger(__name__)

_NAK = struct.Struct("<BBH")
# Commands refused with BUSY while an exposure is in progress.
_BLOCKED_WHEN_BUSY = frozenset(
    {Command.LIGHT_ON, Command.LIGHT_OFF, Command.SET_EXPOSURE, Command.TRIGGER}
)


@dataclass(frozen=True)
class FaultPlan:
    """Random faults of a simulated controller, reproducible from ``seed``.

    Probabilities are per frame (``damage_*``), per byte (``drop_*``,
    ``corrupt_*``) or per reply (``garbage_tx``, ``delay_probability``).
    ``rx`` is host to controller, ``tx`` controller to host.

    Attributes
    ----------
    seed
        Seed of the fault generators (one per direction).
    damage_rx, damage_tx
        Probability that a frame is damaged on its way: one of its bytes (the
        SOF included, chosen uniformly) is lost or has one bit flipped, with
        equal chances. This is the line's frame error rate, whatever the
        frame's length (``--sim-fault-rate``); a received frame is one raw
        SOF and the bytes up to the next.
    drop_rx, corrupt_rx
        Probability that a received byte is lost / has one bit flipped.
    drop_tx, corrupt_tx
        Same for sent bytes.
    garbage_tx
        Probability that a reply is preceded by 1-16 random bytes (which may
        contain SOF and look like the start of a frame).
    delay_probability, delay_s
        Probability that a reply is held back, and the most it is held
        (uniform in ``[0, delay_s]``).
    latency_s
        Fixed delay of every reply.
    byte_gap_s
        When positive, replies are written one byte at a time with this gap.
    failed_lamps, failed_cameras
        Units that are broken from power-up: the fault is latched (and the
        command NAKed) the first time a command drives them.
    """

    seed: int = 0
    damage_rx: float = 0.0
    damage_tx: float = 0.0
    drop_rx: float = 0.0
    corrupt_rx: float = 0.0
    drop_tx: float = 0.0
    corrupt_tx: float = 0.0
    garbage_tx: float = 0.0
    delay_probability: float = 0.0
    delay_s: float = 0.0
    latency_s: float = 0.0
    byte_gap_s: float = 0.0
    failed_lamps: frozenset[int] = field(default_factory=frozenset)
    failed_cameras: frozenset[int] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        for name in (
            "damage_rx",
            "damage_tx",
            "drop_rx",
            "corrupt_rx",
            "drop_tx",
            "corrupt_tx",
            "garbage_tx",
            "delay_probability",
        ):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"FaultPlan.{name} = {value} is not a probability")
        for name in ("delay_s", "latency_s", "byte_gap_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"FaultPlan.{name} must be >= 0")
        object.__setattr__(self, "failed_lamps", frozenset(self.failed_lamps))
        object.__setattr__(self, "failed_cameras", frozenset(self.failed_cameras))


@dataclass(frozen=True)
class TriggerEvent:
    """One executed ``TRIGGER``, as a simulated camera would see it.

    Attributes
    ----------
    trigger_id, timestamp_us
        As returned to the host.
    cameras
        Triggered camera indices, ascending.
    exposures_us
        Exposure of each triggered camera, in the order of ``cameras``.
    lights_on
        LEDs lit at the trigger.
    """

    trigger_id: int
    timestamp_us: int
    cameras: tuple[int, ...]
    exposures_us: tuple[int, ...]
    lights_on: frozenset[int]


@dataclass
class SimStats:
    """Counters of a simulated controller (a snapshot; see ``stats``).

    Attributes
    ----------
    frames_received
        Intact frames received (including retransmissions).
    rx_errors
        Damaged frames received (parser errors plus injected corruptions).
    garbage_bytes
        Received bytes that were outside any frame.
    replays
        Retransmitted commands answered from the reply cache.
    replies_sent
        Reply frames put on the line (duplicates included).
    replies_dropped
        Replies withheld by :meth:`SimulatedDomeController.drop_replies`.
    requests_ignored
        Requests withheld by :meth:`SimulatedDomeController.ignore_requests`.
    executed
        Commands executed, by name (replays are not executions).
    frames_in
        Frames that arrived on the line (raw SOFs received, before damage).
    damaged_in, damaged_out
        Frames damaged by ``FaultPlan.damage_rx`` / ``damage_tx`` (out of
        ``frames_in`` / ``replies_sent``).
    """

    frames_received: int = 0
    rx_errors: int = 0
    garbage_bytes: int = 0
    replays: int = 0
    replies_sent: int = 0
    replies_dropped: int = 0
    requests_ignored: int = 0
    executed: Counter[str] = field(default_factory=Counter)
    frames_in: int = 0
    damaged_in: int = 0
    damaged_out: int = 0


def _stuff(raw: bytes) -> bytes:
    return raw.replace(b"\x7d", b"\x7d\x5d").replace(b"\x7e", b"\x7d\x5e")


def _wire(frame: Frame, *, bad_crc: bool = False) -> bytes:
    """Encode ``frame``; with ``bad_crc`` its CRC is off by one bit (a damaged reply)."""
    body = struct.pack("<BBBH", frame.version, frame.seq, frame.code, len(frame.payload))
    body += frame.payload
    crc = crc16_ccitt_false(body) ^ (0x0001 if bad_crc else 0)
    return bytes([SOF]) + _stuff(body + struct.pack("<H", crc))


class SimulatedDomeController:
    """A dome controller simulated on a pseudo-terminal.

    Parameters
    ----------
    led_count, camera_count
        Units of the dome (the paper's dome: 150 LEDs, 16 cameras).
    device_id, firmware
        What ``IDENTIFY`` answers.
    faults
        Random fault plan (default: a clean line).
    max_exposure_us
        Longest exposure ``SET_EXPOSURE`` accepts.
    default_exposure_us
        Exposure of every camera at power-up.
    clock
        Monotonic clock in seconds, for uptime, timestamps and exposure ends.
    on_trigger
        Called (in the controller thread) with a :class:`TriggerEvent` for
        every executed trigger; a simulated camera hooks in here.

    Attributes
    ----------
    port
        Path of the pseudo-terminal's slave device: give it to
        :class:`~pipeline.capture.controller.SerialController`.

    Examples
    --------
    >>> with SimulatedDomeController() as sim, SerialController(sim.port) as ctl:
    ...     ctl.light_on(3)
    """

    def __init__(
        self,
        *,
        led_count: int = 150,
        camera_count: int = 16,
        device_id: str = "SIM-DOME-0001",
        firmware: tuple[int, int, int] = (1, 0, 0),
        faults: FaultPlan | None = None,
        max_exposure_us: int = 2_000_000,
        default_exposure_us: int = 1_000,
        clock: Callable[[], float] = time.monotonic,
        on_trigger: Callable[[TriggerEvent], None] | None = None,
    ):
        if not 1 <= led_count <= min(MAX_LIGHTS_IN_STATUS, ALL_LEDS):
            raise ValueError(f"led_count {led_count} is not in 1..{MAX_LIGHTS_IN_STATUS}")
        if not 1 <= camera_count <= MAX_CAMERAS:
            raise ValueError(f"camera_count {camera_count} is not in 1..{MAX_CAMERAS}")
        if not 1 <= default_exposure_us <= max_exposure_us:
            raise ValueError("default_exposure_us must be in 1..max_exposure_us")
        self.led_count = led_count
        self.camera_count = camera_count
        self._info = DeviceInfo(device_id, tuple(firmware), led_count, camera_count)
        self._info.to_bytes()  # validate the id now, not in the thread
        self.max_exposure_us = max_exposure_us
        self._clock = clock
        self._t0 = clock()
        self._on_trigger = on_trigger

        self._lock = threading.RLock()
        self._plan = faults or FaultPlan()
        self._rng_rx = random.Random(f"{self._plan.seed}:rx")
        self._rng_tx = random.Random(f"{self._plan.seed}:tx")
        self._parser = FrameParser()
        self._stats = SimStats()

        # Device state.
        self._lights: set[int] = set()
        self._exposures = dict.fromkeys(range(camera_count), default_exposure_us)
        self._failed_lamps = set(self._plan.failed_lamps)
        self._failed_cameras = set(self._plan.failed_cameras)
        self._fault_log: dict[tuple[int, int], FaultReport] = {}
        self._triggers: list[TriggerEvent] = []
        self._trigger_id = 0
        self._exposure_end = -math.inf
        self._busy_until = -math.inf
        self._last_key: tuple[int, int, bytes] | None = None
        self._last_reply: Frame | None = None

        # One-shot faults.
        self._drop_replies = 0
        self._corrupt_replies = 0
        self._duplicate_replies = 0
        self._delays: list[float] = []
        self._ignore_requests = 0
        self._corrupt_requests = 0
        self._damage_in: list[tuple[int, int | None]] = []
        self._damage_out: list[tuple[int, int | None]] = []
        self._disconnect_budget: int | None = None
        self._disconnect_close = False
        self._silent = False
        self._hung_up = False

        # Line.
        self._scheduled: list[tuple[float, int, bytes]] = []
        self._counter = 0
        self._out = bytearray()
        self._stop = False
        self._closed = False
        self.error: BaseException | None = None
        """Exception that stopped the controller thread, if any (a simulator bug)."""

        self._master, self._slave = os.openpty()
        self._wake_r = self._wake_w = -1
        try:
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.port: str = os.ttyname(self._slave)
            self._wake_r, self._wake_w = os.pipe()
            os.set_blocking(self._wake_r, False)
            os.set_blocking(self._wake_w, False)
            self._thread = threading.Thread(
                target=self._run, name=f"sim-dome-controller {self.port}", daemon=True
            )
            self._thread.start()
        except BaseException:
            self._close_fds()
            raise

    # ----------------------------------------------------------------------------------------
    # Life cycle

    def close(self) -> None:
        """Stop the thread and close every descriptor. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop = True
        self._wake()
        self._thread.join(timeout=5.0)
        if self._thread.is_alive():  # pragma: no cover - would be a simulator bug
            _log.error("simulated controller thread did not stop")
            return
        self._close_fds()

    def _close_fds(self) -> None:
        for name in ("_master", "_slave", "_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd is not None and fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, -1)

    def __enter__(self) -> SimulatedDomeController:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except (BlockingIOError, OSError):
            pass  # a wake-up is already pending, or we are closing

    # ----------------------------------------------------------------------------------------
    # Observation (thread-safe snapshots)

    @property
    def lights_on(self) -> frozenset[int]:
        """LEDs lit now."""
        with self._lock:
            return frozenset(self._lights)

    @property
    def exposures(self) -> dict[int, int]:
        """Exposure of every camera, µs."""
        with self._lock:
            return dict(self._exposures)

    @property
    def triggers(self) -> list[TriggerEvent]:
        """Every executed trigger, in order."""
        with self._lock:
            return list(self._triggers)

    @property
    def fault_reports(self) -> tuple[FaultReport, ...]:
        """Latched faults, oldest first."""
        with self._lock:
            return tuple(self._fault_log.values())

    @property
    def stats(self) -> SimStats:
        """A snapshot of the counters."""
        with self._lock:
            self._stats.garbage_bytes = self._parser.garbage_bytes
            return replace(self._stats, executed=Counter(self._stats.executed))

    @property
    def disconnected(self) -> bool:
        """Whether an injected disconnect has taken effect."""
        with self._lock:
            return self._silent

    # ----------------------------------------------------------------------------------------
    # Fault injection (thread-safe; each takes effect for the next matching events)

    def set_faults(self, plan: FaultPlan) -> None:
        """Replace the random fault plan (the generators are reseeded from ``plan.seed``)."""
        with self._lock:
            self._plan = plan
            self._rng_rx = random.Random(f"{plan.seed}:rx")
            self._rng_tx = random.Random(f"{plan.seed}:tx")
            self._failed_lamps |= plan.failed_lamps
            self._failed_cameras |= plan.failed_cameras

    def drop_replies(self, n: int = 1) -> None:
        """Execute the next ``n`` commands but lose their replies."""
        with self._lock:
            self._drop_replies += n

    def corrupt_replies(self, n: int = 1) -> None:
        """Send the next ``n`` replies with a wrong CRC."""
        with self._lock:
            self._corrupt_replies += n

    def duplicate_replies(self, n: int = 1) -> None:
        """Send each of the next ``n`` replies twice."""
        with self._lock:
            self._duplicate_replies += n

    def delay_replies(self, seconds: float, n: int = 1) -> None:
        """Hold each of the next ``n`` replies back by ``seconds``."""
        with self._lock:
            self._delays.extend([float(seconds)] * n)

    def ignore_requests(self, n: int = 1) -> None:
        """Lose the next ``n`` intact requests before they are executed."""
        with self._lock:
            self._ignore_requests += n

    def corrupt_requests(self, n: int = 1) -> None:
        """Treat the next ``n`` intact requests as damaged (NAK ``BAD_CRC``)."""
        with self._lock:
            self._corrupt_requests += n

    def damage_requests(self, n: int = 1, *, offset: int, bit: int | None = None) -> None:
        """Damage the next ``n`` frames that arrive, at byte ``offset`` on the wire
        (0 is the SOF, 2 the SEQ of a frame whose header needs no stuffing): the byte
        is lost, or with ``bit`` has that bit flipped. Frames too short are left alone."""
        with self._lock:
            self._damage_in.extend([(offset, bit)] * n)

    def damage_replies(self, n: int = 1, *, offset: int, bit: int | None = None) -> None:
        """Damage the next ``n`` reply frames as :meth:`damage_requests` does requests."""
        with self._lock:
            self._damage_out.extend([(offset, bit)] * n)

    def send_garbage(self, data: bytes) -> None:
        """Put raw bytes on the line now (line noise, a half frame, ...)."""
        with self._lock:
            self._schedule(bytes(data), 0.0)
        self._wake()

    def busy(self, seconds: float) -> None:
        """Refuse commands that move hardware with ``BUSY`` for ``seconds``."""
        with self._lock:
            self._busy_until = max(self._busy_until, self._clock() + seconds)

    def fail_lamp(self, led: int) -> None:
        """Make LED ``led`` fail: it goes dark now if lit, and never lights again."""
        with self._lock:
            self._failed_lamps.add(led)
            if led in self._lights:
                self._lights.discard(led)
                self._latch(FaultKind.LAMP_FAILED, led)

    def fail_camera(self, camera: int) -> None:
        """Make the trigger line of ``camera`` fail."""
        with self._lock:
            self._failed_cameras.add(camera)

    def disconnect(self, after_bytes: int = 0, *, close: bool = False) -> None:
        """Stop answering after ``after_bytes`` more bytes have been sent.

        A small ``after_bytes`` cuts the next reply in the middle of its
        frame. With ``close`` the master side of the pseudo-terminal is then
        closed (the host sees a hang-up); otherwise the controller stays
        silent, reading and discarding whatever it is sent.
        """
        if after_bytes < 0:
            raise ValueError("after_bytes must be >= 0")
        with self._lock:
            self._disconnect_budget = after_bytes
            self._disconnect_close = close
        self._wake()

    # ----------------------------------------------------------------------------------------
    # Thread

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # pragma: no cover - a simulator bug; tests check .error
            self.error = exc
            _log.exception("simulated controller thread failed")

    def _loop(self) -> None:
        while True:
            with self._lock:
                if self._stop:
                    return
                now = time.monotonic()
                while self._scheduled and self._scheduled[0][0] <= now:
                    self._out += heapq.heappop(self._scheduled)[2]
                if self._disconnect_budget == 0 and not self._silent:
                    self._go_silent()
                timeout = self._scheduled[0][0] - now if self._scheduled else None
                master = None if self._hung_up else self._master
                want_write = bool(self._out) and not self._silent
            rlist = [self._wake_r] if master is None else [self._wake_r, master]
            wlist = [master] if want_write and master is not None else []
            readable, writable, _ = select.select(rlist, wlist, [], timeout)
            if self._wake_r in readable:
                try:
                    while os.read(self._wake_r, 256):
                        pass
                except BlockingIOError:
                    pass
            if master is None:
                continue
            if master in readable:
                try:
                    data = os.read(master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:  # EIO: no slave open (we hold one, so transient)
                    data = b""
                    time.sleep(0.005)
                if data:
                    self._receive(data)
            if master in writable:
                self._flush()

    def _go_silent(self) -> None:
        self._silent = True
        self._out.clear()
        self._scheduled.clear()
        if self._disconnect_close and not self._hung_up:
            self._hung_up = True
            try:
                os.close(self._master)
            except OSError:
                pass
            self._master = -1

    def _flush(self) -> None:
        with self._lock:
            if self._silent or not self._out:
                return
            chunk = bytes(self._out)
            if self._disconnect_budget is not None:
                chunk = chunk[: self._disconnect_budget]
            try:
                written = os.write(self._master, chunk)
            except BlockingIOError:
                return
            except OSError as exc:
                _log.debug("simulated controller: write failed: %s", exc)
                return
            del self._out[:written]
            if self._disconnect_budget is not None:
                self._disconnect_budget -= written
                if self._disconnect_budget == 0:
                    self._go_silent()

    def _schedule(self, data: bytes, delay: float) -> None:
        if not data:
            return
        due = time.monotonic() + delay
        gap = self._plan.byte_gap_s
        pieces = [data[i : i + 1] for i in range(len(data))] if gap > 0 else [data]
        for k, piece in enumerate(pieces):
            self._counter += 1
            heapq.heappush(self._scheduled, (due + k * gap, self._counter, piece))

    def _receive(self, data: bytes) -> None:
        with self._lock:
            if self._silent:
                return
            plan = self._plan
            starts = data.count(SOF)
            self._stats.frames_in += starts
            if self._damage_in and starts:
                data = self._damage_next_requests(data)
            if plan.damage_rx and starts:
                data, hit = _damage_frames(data, self._rng_rx, plan.damage_rx)
                self._stats.damaged_in += hit
            if plan.drop_rx or plan.corrupt_rx:
                data = _damage(data, self._rng_rx, plan.drop_rx, plan.corrupt_rx)
            frames = self._parser.feed(data)
            for err in self._parser.take_errors():
                self._stats.rx_errors += 1
                nak = {
                    FrameErrorKind.BAD_CRC: ErrorCode.BAD_CRC,
                    FrameErrorKind.BAD_VERSION: ErrorCode.BAD_VERSION,
                    FrameErrorKind.OVERSIZE: ErrorCode.OVERSIZE,
                }.get(err.kind)
                if nak is not None and err.seq is not None:
                    self._reply(self._nak(err.seq, err.code or 0, nak, 0))
            for frame in frames:
                self._handle(frame)

    def _damage_next_requests(self, data: bytes) -> bytes:
        pieces, k = [], data.find(SOF)
        pieces.append(data[:k])
        while k >= 0:
            nxt = data.find(SOF, k + 1)
            piece = data[k:] if nxt < 0 else data[k:nxt]
            if self._damage_in:
                piece = _damage_at(piece, *self._damage_in.pop(0))
            pieces.append(piece)
            k = nxt
        return b"".join(pieces)

    def _handle(self, frame: Frame) -> None:
        if self._ignore_requests:
            self._ignore_requests -= 1
            self._stats.requests_ignored += 1
            return
        if self._corrupt_requests:
            self._corrupt_requests -= 1
            self._stats.rx_errors += 1
            self._reply(self._nak(frame.seq, frame.code, ErrorCode.BAD_CRC, 0))
            return
        self._stats.frames_received += 1
        key = (frame.seq, frame.code, frame.payload)
        if frame.code != Command.IDENTIFY and key == self._last_key:
            self._stats.replays += 1
            self._reply(self._last_reply)
            return
        reply, cacheable, event = self._execute(frame)
        if cacheable:
            self._last_key, self._last_reply = key, reply
        if event is not None and self._on_trigger is not None:
            try:
                self._on_trigger(event)
            except Exception:
                _log.exception("on_trigger callback failed")
        self._reply(reply)

    # ----------------------------------------------------------------------------------------
    # Replies

    @staticmethod
    def _ack(seq: int, command: int, data: bytes = b"") -> Frame:
        return Frame(seq, ReplyCode.ACK, bytes([command]) + data, VERSION)

    @staticmethod
    def _nak(seq: int, command: int, error: ErrorCode, detail: int) -> Frame:
        return Frame(seq, ReplyCode.NAK, _NAK.pack(command & 0xFF, error, detail & 0xFFFF))

    def _reply(self, frame: Frame) -> None:
        plan = self._plan
        if self._drop_replies:
            self._drop_replies -= 1
            self._stats.replies_dropped += 1
            return
        bad_crc = False
        if self._corrupt_replies:
            self._corrupt_replies -= 1
            bad_crc = True
        delay = plan.latency_s
        if self._delays:
            delay += self._delays.pop(0)
        rng = self._rng_tx
        if plan.delay_probability and rng.random() < plan.delay_probability:
            delay += rng.uniform(0.0, plan.delay_s)
        copies = 1
        if self._duplicate_replies:
            self._duplicate_replies -= 1
            copies = 2
        for _ in range(copies):
            data = wire = _wire(frame, bad_crc=bad_crc)
            if self._damage_out:
                data = wire = _damage_at(wire, *self._damage_out.pop(0))
            if plan.garbage_tx and rng.random() < plan.garbage_tx:
                data = (
                    bytes(rng.choice((SOF, rng.randrange(256))) for _ in range(rng.randint(1, 16)))
                    + data
                )
            if plan.damage_tx and rng.random() < plan.damage_tx:
                # The reply frame itself, not the garbage before it.
                start = len(data) - len(wire)
                data = data[:start] + _damage_one(wire, rng)
                self._stats.damaged_out += 1
            if plan.drop_tx or plan.corrupt_tx:
                data = _damage(data, rng, plan.drop_tx, plan.corrupt_tx)
            self._schedule(data, delay)
            self._stats.replies_sent += 1

    # ----------------------------------------------------------------------------------------
    # Commands

    def _uptime_us(self) -> int:
        return max(0, int((self._clock() - self._t0) * 1e6))

    def _latch(self, kind: FaultKind, index: int) -> None:
        key = (int(kind), index)
        if key not in self._fault_log and len(self._fault_log) < MAX_FAULTS_PER_REPLY:
            self._fault_log[key] = FaultReport(int(kind), index, self._uptime_us() // 1000)

    def _flags(self) -> FaultFlag:
        flags = FaultFlag.NONE
        kinds = {kind for kind, _ in self._fault_log}
        if FaultKind.LAMP_FAILED in kinds:
            flags |= FaultFlag.LAMP_FAILED
        if FaultKind.CAMERA_FAILED in kinds:
            flags |= FaultFlag.CAMERA_FAILED
        if self._stats.rx_errors:
            flags |= FaultFlag.RX_ERRORS
        if self._clock() < self._exposure_end:
            flags |= FaultFlag.BUSY
        return flags

    def _check_mask(self, mask: int) -> bool:
        return mask != 0 and mask >> self.camera_count == 0

    def _execute(self, frame: Frame) -> tuple[Frame, bool, TriggerEvent | None]:
        """Run one command: (reply, whether it may be replayed, trigger event)."""
        seq, code = frame.seq, frame.code
        try:
            command = Command(code)
        except ValueError:
            return self._nak(seq, code, ErrorCode.UNKNOWN_COMMAND, code), True, None
        try:
            args = unpack_request(command, frame.payload)
        except PayloadError as exc:
            return self._nak(seq, code, exc.error, exc.detail), True, None
        if command in _BLOCKED_WHEN_BUSY:
            left = max(self._busy_until, self._exposure_end) - self._clock()
            if left > 0:
                ms = min(0xFFFF, max(1, math.ceil(left * 1000)))
                return self._nak(seq, code, ErrorCode.BUSY, ms), False, None
        self._stats.executed[command.name] += 1
        event = None

        def nak(error: ErrorCode, detail: int = 0) -> Frame:
            return self._nak(seq, code, error, detail)

        if command is Command.IDENTIFY:
            reply = self._ack(seq, code, self._info.to_bytes())
        elif command is Command.LIGHT_ON:
            (led,) = args
            if led >= self.led_count:
                reply = nak(ErrorCode.BAD_ARGUMENT, 0)
            elif led in self._failed_lamps:
                self._lights.discard(led)
                self._latch(FaultKind.LAMP_FAILED, led)
                reply = nak(ErrorCode.LAMP_FAILED, led)
            else:
                self._lights.add(led)
                reply = self._ack(seq, code)
        elif command is Command.LIGHT_OFF:
            (led,) = args
            if led == ALL_LEDS:
                self._lights.clear()
                reply = self._ack(seq, code)
            elif led >= self.led_count:
                reply = nak(ErrorCode.BAD_ARGUMENT, 0)
            else:
                self._lights.discard(led)
                reply = self._ack(seq, code)
        elif command is Command.SET_EXPOSURE:
            mask, us = args
            if not self._check_mask(mask):
                reply = nak(ErrorCode.BAD_ARGUMENT, 0)
            elif not 1 <= us <= self.max_exposure_us:
                reply = nak(ErrorCode.BAD_ARGUMENT, 1)
            elif failed := self._failed_in(mask):
                reply = nak(ErrorCode.CAMERA_FAILED, failed[0])
            else:
                for cam in mask_to_cameras(mask):
                    self._exposures[cam] = us
                reply = self._ack(seq, code)
        elif command is Command.TRIGGER:
            (mask,) = args
            if not self._check_mask(mask):
                reply = nak(ErrorCode.BAD_ARGUMENT, 0)
            elif failed := self._failed_in(mask):
                reply = nak(ErrorCode.CAMERA_FAILED, failed[0])
            else:
                cams = mask_to_cameras(mask)
                exposures = tuple(self._exposures[c] for c in cams)
                self._trigger_id = (self._trigger_id + 1) & 0xFFFFFFFF
                stamp = self._uptime_us()
                self._exposure_end = self._clock() + max(exposures) / 1e6
                event = TriggerEvent(
                    self._trigger_id, stamp, cams, exposures, frozenset(self._lights)
                )
                self._triggers.append(event)
                reply = self._ack(seq, code, TriggerInfo(self._trigger_id, stamp).to_bytes())
        elif command is Command.STATUS:
            status = DeviceStatus(
                self._uptime_us(), self._flags(), self._stats.rx_errors, tuple(self._lights)
            )
            reply = self._ack(seq, code, status.to_bytes())
        else:  # Command.FAULTS
            reply = self._ack(seq, code, encode_faults(tuple(self._fault_log.values())))
        return reply, True, event

    def _failed_in(self, mask: int) -> list[int]:
        failed = [c for c in mask_to_cameras(mask) if c in self._failed_cameras]
        for cam in failed:
            self._latch(FaultKind.CAMERA_FAILED, cam)
        return failed


def _damage(data: bytes, rng: random.Random, drop: float, corrupt: float) -> bytes:
    out = bytearray()
    for b in data:
        if drop and rng.random() < drop:
            continue
        if corrupt and rng.random() < corrupt:
            b ^= 1 << rng.randrange(8)
        out.append(b)
    return bytes(out)


def _damage_at(frame: bytes, offset: int, bit: int | None) -> bytes:
    """``frame`` with byte ``offset`` lost (``bit`` None) or with ``bit`` flipped."""
    if not 0 <= offset < len(frame):
        return frame
    if bit is None:
        return frame[:offset] + frame[offset + 1 :]
    return frame[:offset] + bytes([frame[offset] ^ 1 << bit]) + frame[offset + 1 :]


def _damage_one(frame: bytes, rng: random.Random) -> bytes:
    """``frame`` with one byte, chosen uniformly, lost or with one bit flipped."""
    k = rng.randrange(len(frame))
    if rng.random() < 0.5:
        return frame[:k] + frame[k + 1 :]
    return frame[:k] + bytes([frame[k] ^ 1 << rng.randrange(8)]) + frame[k + 1 :]


def _damage_frames(data: bytes, rng: random.Random, p: float) -> tuple[bytes, int]:
    """Damage each frame that starts in ``data`` (at a raw SOF) with probability ``p``.

    Bytes before the first SOF belong to a frame that started in an earlier read and
    had its draw then. Returns the bytes and the number of frames damaged.
    """
    first = data.find(SOF)
    if first < 0:
        return data, 0
    pieces = [data[:first]]
    hit = 0
    while first >= 0:
        nxt = data.find(SOF, first + 1)
        piece = data[first:] if nxt < 0 else data[first:nxt]
        if rng.random() < p:
            piece = _damage_one(piece, rng)
            hit += 1
        pieces.append(piece)
        first = nxt
    return b"".join(pieces), hit
