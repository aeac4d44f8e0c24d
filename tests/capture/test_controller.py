"""The real serial driver against the simulated controller, through a pseudo-terminal.

Every command, every injected fault (recovered, or a clear error naming the
command), duplicate-reply handling, at-most-once execution of retried
commands, and clean shutdown. Timeouts are generous where success is
expected and short only where a timeout is the expected outcome.
"""

from __future__ import annotations

import json
import os
import threading
import time

import pytest
import serial

from pipeline.capture.controller import Controller, ControllerError, SerialController
from pipeline.capture.protocol import (
    Command,
    DeviceInfo,
    ErrorCode,
    FaultFlag,
    FaultKind,
    Frame,
    FrameParser,
    ReplyCode,
    TriggerInfo,
    decode_ack,
    decode_nak,
    encode_frame,
)
from pipeline.capture.sim_controller import FaultPlan, SimulatedDomeController
from pipeline.core.errors import DeviceError, StafError

GENEROUS = 2.0  # reply timeout where a reply is expected (a loaded CI machine is slow)


@pytest.fixture
def ctl(sim):
    with SerialController(sim.port, timeout=GENEROUS) as driver:
        yield driver


def fast(sim, **kwargs) -> SerialController:
    """A driver with short timeouts, for tests where timeouts are expected."""
    kwargs.setdefault("timeout", 0.2)
    kwargs.setdefault("retries", 5)
    return SerialController(sim.port, **kwargs)


def wait_for(predicate, seconds: float = 5.0, step: float = 0.005):
    deadline = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        time.sleep(step)


# ------------------------------------------------------------------------------------------
# Every command on a clean line


def test_is_a_controller_and_identifies(sim):
    with SimulatedDomeController(
        led_count=80, camera_count=4, device_id="DOME-B", firmware=(2, 3, 4)
    ) as other:
        with SerialController(other.port, timeout=GENEROUS) as driver:
            assert isinstance(driver, Controller)
            assert driver.info == DeviceInfo("DOME-B", (2, 3, 4), 80, 4)
            assert driver.identify() == driver.info
            assert driver.info.firmware_version == "2.3.4"
    with pytest.raises(TypeError):
        Controller()


def test_light_on_off(sim, ctl):
    for led in (0, 5, 149):
        ctl.light_on(led)
    assert sim.lights_on == {0, 5, 149}
    assert ctl.status().lights_on == (0, 5, 149)
    ctl.light_off(5)
    assert sim.lights_on == {0, 149}
    ctl.light_off()
    assert sim.lights_on == frozenset()
    assert ctl.status().lights_on == ()


def test_set_exposure_and_trigger():
    events = []
    with SimulatedDomeController(on_trigger=events.append) as sim:
        with SerialController(sim.port, timeout=GENEROUS) as ctl:
            _exposure_and_trigger(sim, ctl, events)


def _exposure_and_trigger(sim, ctl, events):
    ctl.set_exposure([0, 1], 2_000)
    ctl.set_exposure(range(2, 16), 82_000 // 100)
    assert sim.exposures[0] == 2_000 and sim.exposures[15] == 820
    ctl.light_on(7)
    first = ctl.trigger([0, 1, 5])
    second = ctl.trigger(range(16))
    assert isinstance(first, TriggerInfo)
    assert second.trigger_id == first.trigger_id + 1
    assert second.timestamp_us >= first.timestamp_us + 1_999  # waited out the 2 ms exposure
    (t1, t2) = sim.triggers
    assert t1.cameras == (0, 1, 5) and t1.exposures_us == (2_000, 2_000, 820)
    assert t1.lights_on == {7}
    assert (t1.trigger_id, t1.timestamp_us) == (first.trigger_id, first.timestamp_us)
    assert t2.cameras == tuple(range(16))
    assert events == [t1, t2]


def test_status_and_faults_on_a_healthy_dome(ctl):
    before = ctl.status()
    assert before.fault_flags == FaultFlag.NONE
    assert before.rx_errors == 0
    assert ctl.status().uptime_us >= before.uptime_us
    assert ctl.faults() == ()


def test_line_is_eight_bit_clean():
    """Control characters (XON/XOFF, CR, LF, ^C) and the frame bytes pass untouched."""
    with SimulatedDomeController(max_exposure_us=0xFFFFFFFF) as sim:
        with SerialController(sim.port, timeout=GENEROUS) as ctl:
            leds = [0x03, 0x0A, 0x0D, 0x11, 0x13, 0x1A, 0x7D, 0x7E, 0x7F]
            for led in leds:
                ctl.light_on(led)
            assert ctl.status().lights_on == tuple(leds)
            value = 0x0D137E11
            ctl.set_exposure([3], value)
            assert sim.exposures[3] == value


def test_device_refusals_raise_naming_the_command(sim, ctl):
    cases = [
        (lambda: ctl.light_on(150), "controller: LIGHT_ON 150 failed: bad argument"),
        (lambda: ctl.light_off(400), "controller: LIGHT_OFF 400 failed: bad argument"),
        (lambda: ctl.trigger([16]), "controller: TRIGGER cameras 16 failed: bad argument"),
        (
            lambda: ctl.set_exposure([0], 3_000_000),
            "controller: SET_EXPOSURE cameras 0 3000000 us failed: bad argument",
        ),
    ]
    for call, message in cases:
        with pytest.raises(ControllerError) as info:
            call()
        assert str(info.value) == message
        assert info.value.error == ErrorCode.BAD_ARGUMENT
        assert isinstance(info.value, DeviceError) and isinstance(info.value, StafError)
    ctl.light_on(1)  # the line is still in step
    assert sim.lights_on == {1}


@pytest.mark.parametrize(
    "call",
    [
        lambda c: c.light_on(-1),
        lambda c: c.light_on(True),
        lambda c: c.light_on(0xFFFF),
        lambda c: c.light_off(1.5),
        lambda c: c.trigger([]),
        lambda c: c.trigger([32]),
        lambda c: c.set_exposure([0], 0),
        lambda c: c.set_exposure([0], 2.5),
    ],
)
def test_unencodable_arguments_are_value_errors(ctl, call):
    with pytest.raises(ValueError):
        call(ctl)
    assert ctl.status().fault_flags == FaultFlag.NONE


# ------------------------------------------------------------------------------------------
# Lamps and cameras that fail


def test_failed_lamp_is_refused_and_reported():
    with SimulatedDomeController(faults=FaultPlan(failed_lamps={17})) as sim:
        with SerialController(sim.port, timeout=GENEROUS) as ctl:
            assert ctl.faults() == ()  # not known until driven
            with pytest.raises(ControllerError) as info:
                ctl.light_on(17)
            assert str(info.value) == "controller: LIGHT_ON 17 failed: lamp failed"
            assert (info.value.command, info.value.error, info.value.detail) == (
                "LIGHT_ON",
                ErrorCode.LAMP_FAILED,
                17,
            )
            ctl.light_on(18)
            status = ctl.status()
            assert status.lights_on == (18,)
            assert FaultFlag.LAMP_FAILED in status.fault_flags
            (report,) = ctl.faults()
            assert (report.kind, report.index) == (FaultKind.LAMP_FAILED, 17)
            with pytest.raises(ControllerError, match="LIGHT_ON 17 failed: lamp failed"):
                ctl.light_on(17)
            assert len(ctl.faults()) == 1  # latched once
            assert ctl.log[-2].outcome == "nak: lamp failed"


def test_lamp_failing_while_lit(sim, ctl):
    ctl.light_on(4)
    ctl.light_on(5)
    sim.fail_lamp(4)
    assert ctl.status().lights_on == (5,)
    assert [(r.kind, r.index) for r in ctl.faults()] == [(FaultKind.LAMP_FAILED, 4)]


def test_failed_camera(sim, ctl):
    sim.fail_camera(3)
    with pytest.raises(ControllerError) as info:
        ctl.trigger([2, 3])
    assert str(info.value) == "controller: TRIGGER cameras 2-3 failed: camera failed"
    assert info.value.detail == 3
    with pytest.raises(ControllerError, match="SET_EXPOSURE cameras 3 100 us failed"):
        ctl.set_exposure([3], 100)
    ctl.trigger([2])
    assert [(r.kind, r.index) for r in ctl.faults()] == [(FaultKind.CAMERA_FAILED, 3)]
    assert FaultFlag.CAMERA_FAILED in ctl.status().fault_flags


# ------------------------------------------------------------------------------------------
# Busy


def test_busy_during_exposure_is_waited_out(sim, ctl):
    ctl.set_exposure([0], 250_000)
    t0 = time.monotonic()
    ctl.trigger([0])
    assert FaultFlag.BUSY in ctl.status().fault_flags  # STATUS is answered while busy
    ctl.light_on(1)  # refused with BUSY until the exposure ends, then done
    assert time.monotonic() - t0 >= 0.25
    assert any(e.startswith("busy") for e in ctl.log[-1].events)
    assert ctl.log[-1].outcome == "ok"
    assert sim.lights_on == {1}


def test_busy_for_too_long_raises(sim):
    with fast(sim, busy_timeout=0.2) as ctl:
        sim.busy(30.0)
        t0 = time.monotonic()
        with pytest.raises(ControllerError) as info:
            ctl.light_on(1)
        assert time.monotonic() - t0 < 1.0
        assert str(info.value) == "controller: LIGHT_ON 1 failed: busy for more than 0.2 s"
        assert info.value.error == ErrorCode.BUSY
        assert ctl.status().lights_on == ()


# ------------------------------------------------------------------------------------------
# Injected line faults: recovered


def test_lost_reply_is_retried_and_not_executed_twice(sim):
    with fast(sim) as ctl:
        sim.drop_replies(1)
        info = ctl.trigger([0])
        record = ctl.log[-1]
        assert record.tries >= 2 and record.events[0] == "timeout"
        assert sim.stats.executed["TRIGGER"] == 1  # the retry was answered from the cache
        assert sim.stats.replays >= 1
        assert [t.trigger_id for t in sim.triggers] == [info.trigger_id]


def test_lost_request_is_retried(sim):
    with fast(sim) as ctl:
        sim.ignore_requests(1)
        ctl.light_on(9)
        assert ctl.log[-1].events[0] == "timeout"
        assert sim.lights_on == {9}
        assert sim.stats.executed["LIGHT_ON"] == 1


def test_damaged_reply_is_retried_at_once(sim):
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        sim.corrupt_replies(1)
        t0 = time.monotonic()
        status = ctl.status()
        assert time.monotonic() - t0 < GENEROUS  # no waiting for the timeout
        assert ctl.log[-1].events == ["damaged reply"]
        assert ctl.log[-1].tries == 2
        assert status.lights_on == ()
        assert ctl.parser.error_counts


def test_damaged_request_is_nakked_and_resent(sim):
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        sim.corrupt_requests(1)
        ctl.light_on(2)
        assert ctl.log[-1].events == ["bad CRC"]
        assert sim.lights_on == {2}
        assert FaultFlag.RX_ERRORS in ctl.status().fault_flags


def test_slow_reply_within_timeout_needs_no_retry(sim, ctl):
    sim.delay_replies(0.05)
    ctl.light_on(3)
    assert ctl.log[-1].tries == 1


def test_late_and_duplicate_replies_are_ignored(sim):
    """A reply that arrives after its retry was answered must not answer a later command."""
    with fast(sim, timeout=0.15) as ctl:
        sim.delay_replies(0.5)
        first = ctl.trigger([0])
        assert ctl.log[-1].events[0] == "timeout"
        # Keep talking until the late original has arrived and been skipped.
        statuses = []

        def late_reply_skipped():
            statuses.append(ctl.status())
            return sum(r.ignored_frames for r in ctl.log) >= 1

        wait_for(late_reply_skipped)
        assert all(s.lights_on == () for s in statuses)
        sim.duplicate_replies(1)
        second = ctl.trigger([1])
        assert second.trigger_id == first.trigger_id + 1
        ignored = sum(r.ignored_frames for r in ctl.log)
        wait_for(lambda: ctl.faults() == () and sum(r.ignored_frames for r in ctl.log) > ignored)
        third = ctl.trigger([2])
        assert third.trigger_id == second.trigger_id + 1
        assert [t.trigger_id for t in sim.triggers] == [
            first.trigger_id,
            second.trigger_id,
            third.trigger_id,
        ]


def test_garbage_on_the_line_is_skipped(sim):
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        fake = encode_frame(200, ReplyCode.ACK, bytes([Command.STATUS]))  # wrong seq
        half = encode_frame(ctl._seq, ReplyCode.ACK, bytes([Command.STATUS]) + bytes(14))[:9]
        sim.send_garbage(b"\x00\xff\x7d\x7e\x01" + fake + bytes(range(256)) + half)
        status = ctl.status()
        assert status.fault_flags == FaultFlag.NONE
        assert ctl.log[-1].tries == 1
        assert ctl.log[-1].ignored_frames == 1
        assert ctl.parser.garbage_bytes > 0


def test_replies_trickling_byte_by_byte():
    with SimulatedDomeController(faults=FaultPlan(byte_gap_s=0.001, latency_s=0.01)) as slow:
        with SerialController(slow.port, timeout=GENEROUS) as ctl:
            ctl.light_on(1)
            ctl.light_on(2)
            assert ctl.status().lights_on == (1, 2)
            assert all(r.tries == 1 for r in ctl.log)


def test_noisy_line_soak():
    """Random drops, bit flips, garbage and delays both ways, seeded: every command
    succeeds within its retries, nothing is executed twice, no reply is taken for
    another command's, and the controller's state ends as the driver believes."""
    plan = FaultPlan(
        seed=7,
        drop_rx=0.002,
        corrupt_rx=0.002,
        drop_tx=0.002,
        corrupt_tx=0.002,
        garbage_tx=0.05,
        delay_probability=0.05,
        delay_s=0.05,
    )
    with SimulatedDomeController() as sim:
        with SerialController(sim.port, timeout=GENEROUS) as ctl:
            sim.set_faults(plan)
            ctl.timeout = 0.12
            ctl.retries = 12
            ids, lit = [], []
            for i in range(60):
                led = (i * 37) % 150
                ctl.light_on(led)
                lit.append(led)
                if len(lit) > 6:
                    ctl.light_off(lit.pop(0))
                ids.append(ctl.trigger([i % 16]).trigger_id)
                if i % 10 == 9:
                    assert set(ctl.status().lights_on) == set(lit)
            sim.set_faults(FaultPlan())
            ctl.timeout = GENEROUS
            assert ids == list(range(ids[0], ids[0] + 60))  # no reply taken for another
            assert [t.trigger_id for t in sim.triggers] == ids  # none executed twice
            assert set(ctl.status().lights_on) == set(lit) == sim.lights_on
            assert sum(r.tries - 1 for r in ctl.log) > 0  # the faults did bite
            assert sim.stats.rx_errors > 0 and ctl.parser.error_counts


# ------------------------------------------------------------------------------------------
# Faults that are not recovered: a clear error naming the command


def test_lost_replies_beyond_the_retry_bound(sim):
    with fast(sim, timeout=0.1, retries=3) as ctl:
        sim.drop_replies(3)
        t0 = time.monotonic()
        with pytest.raises(ControllerError) as info:
            ctl.trigger([0])
        assert str(info.value) == "controller: no reply to TRIGGER after 3 tries (timeout 0.1 s)"
        assert info.value.command == "TRIGGER" and info.value.error is None
        assert time.monotonic() - t0 < 2.0
        assert sim.stats.executed["TRIGGER"] == 1
        assert ctl.log[-1].outcome == "no reply"
        assert ctl.trigger([0]).trigger_id == 2  # the line recovers


def test_damaged_requests_beyond_the_retry_bound(sim):
    with fast(sim, retries=2) as ctl:
        sim.corrupt_requests(2)
        with pytest.raises(ControllerError) as info:
            ctl.light_on(8)
        assert str(info.value) == (
            "controller: LIGHT_ON 8 failed after 2 tries: "
            "the controller kept receiving damaged frames (last: bad CRC)"
        )
        assert info.value.error == ErrorCode.BAD_CRC
        assert sim.lights_on == frozenset()


def test_damaged_replies_beyond_the_retry_bound(sim):
    with fast(sim, retries=2) as ctl:
        sim.corrupt_replies(2)
        with pytest.raises(ControllerError, match=r"no intact reply to STATUS after 2 tries"):
            ctl.status()


def test_controller_goes_silent(sim):
    with fast(sim, timeout=0.1, retries=2, timeouts={"TRIGGER": 0.05}) as ctl:
        assert ctl.timeout_for(Command.TRIGGER) == 0.05
        sim.disconnect()
        wait_for(lambda: sim.disconnected)
        with pytest.raises(ControllerError) as info:
            ctl.trigger([0, 1])
        assert str(info.value) == "controller: no reply to TRIGGER after 2 tries (timeout 0.05 s)"
        with pytest.raises(
            ControllerError, match=r"no reply to STATUS after 2 tries \(timeout 0.1"
        ):
            ctl.status()


def test_silent_in_the_middle_of_a_reply(sim):
    with fast(sim, timeout=0.1, retries=2) as ctl:
        sim.disconnect(after_bytes=6)
        with pytest.raises(ControllerError, match="no reply to STATUS after 2 tries"):
            ctl.status()
        # The half frame was given up once the line went quiet inside it (frame_gap),
        # not kept waiting for; the resend then got no answer at all.
        assert ctl.log[-1].events == ["incomplete reply", "timeout"]
        assert ctl.log[-1].resent == ["incomplete reply"]
        assert ctl.parser.buffered == 0


def test_hang_up_in_the_middle_of_a_reply(sim):
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        sim.disconnect(after_bytes=5, close=True)
        t0 = time.monotonic()
        with pytest.raises(ControllerError) as info:
            ctl.faults()
        assert str(info.value).startswith("controller: FAULTS failed: connection lost (")
        assert time.monotonic() - t0 < GENEROUS  # noticed at once, not by timeout
        assert ctl.log[-1].outcome == "connection lost"
        with pytest.raises(ControllerError, match="LIGHT_ON 1 failed: connection lost earlier"):
            ctl.light_on(1)


def test_handshake_failure_is_reported_and_releases_the_port(sim):
    sim.disconnect()
    wait_for(lambda: sim.disconnected)
    with pytest.raises(ControllerError) as info:
        SerialController(sim.port, timeout=0.05, retries=2)
    assert str(info.value) == "controller: no reply to IDENTIFY after 2 tries (timeout 0.05 s)"


def test_cannot_open_missing_port(tmp_path):
    with pytest.raises(ControllerError, match="controller: cannot open"):
        SerialController(str(tmp_path / "no-such-tty"))


def test_closed_driver_refuses_commands(sim):
    ctl = SerialController(sim.port, timeout=GENEROUS)
    ctl.close()
    ctl.close()
    assert ctl.closed
    with pytest.raises(ControllerError, match="controller: STATUS failed: controller is closed"):
        ctl.status()


# ------------------------------------------------------------------------------------------
# Sessions, sequence numbers, the exchange log


def test_new_session_does_not_replay_the_last_session(sim):
    for _ in range(2):
        with SerialController(sim.port, timeout=GENEROUS) as ctl:
            ctl.trigger([0])  # same seq and arguments in both sessions
    assert sim.stats.executed["TRIGGER"] == 2


def test_sequence_numbers_wrap(sim, ctl):
    for i in range(300):
        ctl.light_on(i % 150)
    seqs = [r.seq for r in ctl.log]
    assert seqs[:3] == [0, 1, 2]
    assert seqs[256] == 0 and len(set(seqs)) == 256
    assert all(r.tries == 1 and r.outcome == "ok" for r in ctl.log)


def test_exchange_log_is_json_ready_and_bounded(sim):
    with SerialController(sim.port, timeout=GENEROUS, log_size=5) as ctl:
        ctl.trigger([0, 1])
        ctl.status()
        ctl.faults()
        with pytest.raises(ControllerError):
            ctl.light_on(999)
        text = json.dumps([r.to_dict() for r in ctl.log])
        records = json.loads(text)
        assert [r["command"] for r in records] == [
            "IDENTIFY",
            "TRIGGER",
            "STATUS",
            "FAULTS",
            "LIGHT_ON",
        ]
        assert records[1]["request"] == "TRIGGER cameras 0-1"
        assert records[1]["reply"]["trigger_id"] == 1
        assert records[2]["reply"]["fault_flags"] in (0, int(FaultFlag.BUSY))
        assert records[3]["reply"] == {"faults": []}
        assert records[4]["outcome"] == "nak: bad argument"
        ctl.status()
        assert len(ctl.log) == 5


def test_driver_is_thread_safe(sim, ctl):
    errors = []

    def work(base):
        try:
            for i in range(20):
                ctl.light_on(base + i)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(b,)) for b in (0, 50, 100)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(sim.lights_on) == 60


def test_rejects_bad_settings(sim):
    bad = [{"timeout": 0}, {"retries": 0}, {"busy_timeout": -1}, {"timeouts": {"X": 1}}]
    for kwargs in [*bad, {"timeouts": {99: 1}}, {"timeouts": {"STATUS": 0}}]:
        with pytest.raises(ValueError):
            SerialController(sim.port, **kwargs)


def test_accepts_an_open_serial_port(sim):
    port = serial.Serial(sim.port, timeout=None)
    with SerialController(port, timeout=GENEROUS) as ctl:
        assert ctl.status().lights_on == ()
        assert port.timeout == 0.01
    assert not port.is_open


# ------------------------------------------------------------------------------------------
# The simulated controller at the byte level (a raw port, no driver)


def raw_exchange(port: serial.Serial, data: bytes, replies: int = 1) -> list[Frame]:
    port.write(data)
    parser, frames = FrameParser(), []
    deadline = time.monotonic() + GENEROUS
    while len(frames) < replies and time.monotonic() < deadline:
        frames += parser.feed(port.read(1) + port.read(port.in_waiting))
    return frames


@pytest.fixture
def raw(sim):
    with serial.Serial(sim.port, timeout=0.01) as port:
        yield port


@pytest.mark.parametrize(
    ("code", "payload", "error"),
    [
        (0x55, b"", ErrorCode.UNKNOWN_COMMAND),
        (ReplyCode.ACK, b"\x01", ErrorCode.UNKNOWN_COMMAND),
        (Command.LIGHT_ON, b"\x01\x00\x00", ErrorCode.BAD_LENGTH),
        (Command.SET_EXPOSURE, b"\x01\x00\x00\x00\x00\x00\x00\x00", ErrorCode.BAD_ARGUMENT),
        (Command.TRIGGER, b"\x00\x00\x00\x00", ErrorCode.BAD_ARGUMENT),
    ],
)
def test_simulator_nak_codes(raw, code, payload, error):
    (reply,) = raw_exchange(raw, encode_frame(42, code, payload))
    assert (reply.seq, reply.code) == (42, ReplyCode.NAK)
    nak = decode_nak(reply.payload)
    assert (nak.command, nak.error) == (code, error)


def test_simulator_naks_damaged_frames_with_their_seq(sim, raw):
    bad = bytearray(encode_frame(77, Command.STATUS))
    bad[-1] ^= 0x10
    other = encode_frame(78, Command.STATUS, version=9)
    big = bytes([0x7E, 1, 79, Command.STATUS, 0xFF, 0xFF])
    replies = raw_exchange(raw, bytes(bad) + other + big, replies=3)
    naks = [(f.seq, decode_nak(f.payload).error) for f in replies]
    assert naks == [
        (77, ErrorCode.BAD_CRC),
        (78, ErrorCode.BAD_VERSION),
        (79, ErrorCode.OVERSIZE),
    ]
    assert sim.stats.rx_errors == 3


def test_simulator_replays_a_retransmission(sim, raw):
    frame = encode_frame(5, Command.TRIGGER, b"\x01\x00\x00\x00")
    first, second = raw_exchange(raw, frame + frame, replies=2)
    assert first == second and decode_ack(first.payload)[0] == Command.TRIGGER
    assert sim.stats.executed["TRIGGER"] == 1 and sim.stats.replays == 1
    # IDENTIFY is always executed (it starts a session and clears the cache).
    ident = encode_frame(6, Command.IDENTIFY)
    raw_exchange(raw, ident + ident, replies=2)
    assert sim.stats.executed["IDENTIFY"] == 2


def test_simulator_survives_random_garbage(sim, raw):
    import random

    rng = random.Random(3)
    noise = bytes(rng.choice((0x7E, 0x7D, 0x01, rng.randrange(256))) for _ in range(20_000))
    raw.write(noise + encode_frame(9, Command.STATUS))
    parser, deadline = FrameParser(), time.monotonic() + GENEROUS
    while time.monotonic() < deadline:
        frames = parser.feed(raw.read(1) + raw.read(raw.in_waiting))
        if any(f.code == ReplyCode.ACK for f in frames):
            break
        assert all(f.code == ReplyCode.NAK for f in frames)  # NAKs of damaged noise frames
    (reply,) = [f for f in frames if f.code == ReplyCode.ACK]
    assert reply.seq == 9 and decode_ack(reply.payload)[0] == Command.STATUS
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        assert ctl.status().lights_on == ()
    assert sim.error is None


# ------------------------------------------------------------------------------------------
# Shutdown


def _open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else set()


def test_no_leaked_threads_or_descriptors():
    fds, threads = _open_fds(), set(threading.enumerate())
    for close_mode in (False, True):
        sim = SimulatedDomeController()
        with SerialController(sim.port, timeout=GENEROUS) as ctl:
            ctl.light_on(1)
            sim.disconnect(close=close_mode)
        sim.close()
        sim.close()  # idempotent
        assert sim.closed
    with SimulatedDomeController() as sim, SerialController(sim.port, timeout=GENEROUS) as ctl:
        ctl.status()
    assert set(threading.enumerate()) == threads
    assert _open_fds() == fds
