"""The time-lapse capture session (paper section 4.1).

A session drives a :class:`~pipeline.capture.controller.Controller` and a set
of :class:`~pipeline.capture.camera.Camera` objects through a plan:

1. calibration captures, once: the wand LED at every stage position
   (``calibration/wand``), a ChArUco board at every pose of the plan, lit by
   one LED (``calibration/board``), the mirror ball under every LED
   (``calibration/mirror_ball``) and the white standard under every
   light/camera pair, averaged over several shots (``calibration/white``);
2. one unit per time frame (``frames/0000`` ...), at its scheduled time: every
   LED of the plan in turn, all cameras triggered together, at each exposure.

Every light/camera image is the HDR merge of the plan's exposures. A unit is
written to a staging folder (one EXR per camera, a ``unit.json`` entry with
times, exposures, the controller's exchange summary and the faults seen) and
renamed into place only when complete, so an interrupted session leaves only
whole units behind; ``resume`` continues after the last of them, whatever
point the session was killed at (before its manifest existed it starts the
session). Each unit starts from a known device state (all LEDs off, every
exposure set again), so a resumed unit sends the same commands as an
uninterrupted one. The session manifest ``capture.json`` holds the plan and
the devices and is rewritten (atomically) after every unit.

Line faults are the driver's business (:class:`~pipeline.capture.controller.SerialController`
resends, with the same sequence number, so nothing is done twice); each unit
records how many frames it had to resend and why (``unit.json``:
``controller.retries`` and ``controller.retries_by_kind``), and
:func:`retry_totals` sums them over a session.

Faults the session works around, and records: a lamp that fails (its
images are skipped), a camera that fails or misses a trigger twice (it is
dropped from the rest of the session). Anything else (the controller stops
answering) stops the session with a one-line :class:`DeviceError`; what was
complete stays.
"""

from __future__ import annotations

import json
import os
import shutil
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core import interrupts
from ..core.capture_folder import (
    CHANNELS,
    FORMAT,
    MANIFEST,
    UNIT_ENTRY,
    VERSION,
    camera_file,
    frame_unit,
    led_channel,
)
from ..core.cluster import RETRIES
from ..core.errors import DeviceError, InputError
from ..core.exr import write_exr
from ..core.folders import read_header, staging_dir, write_text_atomic
from ..core.geometry import PinholeCamera
from ..core.sizes import MAX_FRAMES
from .board import BoardPose, BoardSpec
from .camera import Camera
from .clock import SessionClock
from .controller import Controller, ControllerError
from .dome import STAGE_REPEATABILITY_M, DomeGeometry, stage_repeatability
from .hdr import (
    DEFAULT_EXPOSURES_S,
    ResponseCurve,
    SensorResponse,
    fit_response,
    merge_exposures,
)
from .protocol import ErrorCode


class Operator(ABC):
    """What a person (or a robot) does at the dome during a session."""

    @abstractmethod
    def mount(self, fixture: str) -> None:
        """Put ``fixture`` on the sample holder: ``"wand"``, ``"mirror_ball"``,
        ``"white_standard"`` or ``"sample"``."""

    @abstractmethod
    def move_wand(self, position_m: Sequence[float]) -> None:
        """Move the calibration wand's LED to ``position_m`` (dome frame, metres)."""

    @abstractmethod
    def move_board(self, board: BoardSpec, pose: BoardPose) -> None:
        """Put the ChArUco board (``mount("board")``) in ``pose``, as near as one can: the
        calibration solves for where it really is."""


class PromptOperator(Operator):
    """An operator asked on the terminal (for hardware sessions)."""

    def __init__(self, ask=input):
        self._ask = ask
        self._fixture: str | None = None

    def mount(self, fixture: str) -> None:
        if fixture != self._fixture:
            self._ask(f"mount the {fixture.replace('_', ' ')} and press Enter ")
            self._fixture = fixture

    def move_wand(self, position_m: Sequence[float]) -> None:
        x, y, z = (1000 * float(v) for v in position_m)
        self._ask(f"move the wand to ({x:.1f}, {y:.1f}, {z:.1f}) mm and press Enter ")

    def move_board(self, board: BoardSpec, pose: BoardPose) -> None:
        w, h = board.size_m
        x, y, z = (1000 * v for v in pose.points(np.array([[w / 2, h / 2, 0.0]]))[0])
        face = -pose.rotation[:, 2]
        tilt = np.degrees(np.arccos(np.clip(face[2], -1, 1)))
        azimuth = np.degrees(np.arctan2(face[1], face[0])) % 360
        self._ask(f"put the board's centre at ({x:.0f}, {y:.0f}, {z:.0f}) mm, its face "
                  f"tilted {tilt:.0f} degrees towards azimuth {azimuth:.0f}, and press Enter ")


def wand_positions(half_width_m: float = 0.05, height_m: float = 0.1, steps: int = 6):
    """``(steps**3, 3)`` stage positions filling the working volume above the sample."""
    xy = np.linspace(-half_width_m, half_width_m, steps)
    z = np.linspace(0.0, height_m, steps)
    return np.stack(np.meshgrid(xy, xy, z, indexing="ij"), -1).reshape(-1, 3)


@dataclass(frozen=True)
class MirrorBallSpec:
    """The mirror ball on the sample holder: centre and radius (metres)."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.02)
    radius_m: float = 0.02


@dataclass(frozen=True)
class CapturePlan:
    """What a session captures.

    Attributes
    ----------
    frames, interval_s
        Time frames and the time between their starts (seconds).
    leds, cameras
        LED and camera indices used (default: the upper hemisphere, all).
    exposures_us
        Exposures of every light/camera image (merged to HDR).
    white_shots
        Shots of the white standard averaged per light/camera pair.
    wand
        ``(P, 3)`` stage positions of the wand; empty for no geometric calibration.
    board, board_poses
        The ChArUco board and the poses the operator is asked to put it in (each
        :meth:`BoardPose.to_list`; empty for no board capture).
    response_exposures_us
        The bracket of exposures the cameras' response is measured from, on the
        white standard (empty: the cameras are taken as linear).
    calibration_led
        The LED that lights the board and the response bracket.
    stage_repeatability_m
        Standard deviation of where the wand's stage puts it about where it was sent
        (metres; the stage's data sheet): the calibration's prior on every wand
        position, which fixes the dome frame.
    mirror_ball
        The ball used to locate the LEDs, or ``None`` to skip that capture.
    """

    frames: int
    interval_s: float
    leds: tuple[int, ...]
    cameras: tuple[int, ...]
    exposures_us: tuple[int, ...] = tuple(round(t * 1e6) for t in DEFAULT_EXPOSURES_S)
    white_shots: int = 4
    wand: tuple[tuple[float, float, float], ...] = ()
    mirror_ball: MirrorBallSpec | None = MirrorBallSpec()
    board: BoardSpec | None = None
    board_poses: tuple[tuple[float, ...], ...] = ()
    response_exposures_us: tuple[int, ...] = ()
    calibration_led: int | None = None
    stage_repeatability_m: float = STAGE_REPEATABILITY_M

    def __post_init__(self) -> None:
        if not 1 <= self.frames <= MAX_FRAMES:
            raise InputError(f"capture plan: frames must be 1..{MAX_FRAMES}, got {self.frames}")
        if not 0 <= self.interval_s < float("inf"):
            raise InputError(f"capture plan: interval must be a finite number of seconds "
                             f">= 0, got {self.interval_s}")
        if not self.leds or not self.cameras:
            raise InputError("capture plan: needs at least one LED and one camera")
        if not self.exposures_us or min(self.exposures_us) < 1:
            raise InputError("capture plan: exposures must be positive microseconds")
        if self.white_shots < 1:
            raise InputError("capture plan: white_shots must be at least 1")
        if self.board_poses and self.board is None:
            raise InputError("capture plan: board poses need a board")
        if (self.board_poses or self.response_exposures_us) and self.calibration_led is None:
            raise InputError("capture plan: a board or a response bracket needs the LED "
                             "that lights it (calibration_led)")
        if self.response_exposures_us and min(self.response_exposures_us) < 1:
            raise InputError("capture plan: the response bracket's exposures must be "
                             "positive microseconds")
        for k, pose in enumerate(self.board_poses):
            BoardPose.from_list(pose, f"capture plan: board pose {k}")
        stage_repeatability(self.stage_repeatability_m, "capture plan: the stage's repeatability")

    @property
    def units(self) -> list[str]:
        """Unit names in capture order."""
        names = []
        if self.response_exposures_us:
            names.append("calibration/response")
        if self.wand:
            names.append("calibration/wand")
        if self.board_poses:
            names.append("calibration/board")
        if self.mirror_ball is not None:
            names.append("calibration/mirror_ball")
        names.append("calibration/white")
        return names + [frame_unit(k) for k in range(self.frames)]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["wand"] = [list(p) for p in self.wand]
        d["board"] = None if self.board is None else self.board.to_dict()
        d["board_poses"] = [list(p) for p in self.board_poses]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CapturePlan:
        ball, board = d.get("mirror_ball"), d.get("board")
        return cls(int(d["frames"]), float(d["interval_s"]), tuple(d["leds"]),
                   tuple(d["cameras"]), tuple(d["exposures_us"]), int(d["white_shots"]),
                   tuple(tuple(map(float, p)) for p in d["wand"]),
                   None if ball is None else MirrorBallSpec(tuple(ball["center"]),
                                                            float(ball["radius_m"])),
                   None if board is None else BoardSpec.from_dict(board),
                   tuple(tuple(map(float, p)) for p in d.get("board_poses", ())),
                   tuple(int(v) for v in d.get("response_exposures_us", ())),
                   d.get("calibration_led"),
                   d.get("stage_repeatability_m", STAGE_REPEATABILITY_M))


@dataclass
class _UnitLog:
    """What happened while one unit was captured (its ``unit.json``)."""

    unit: str
    scheduled: float | None = None
    started: float = 0.0
    finished: float = 0.0
    images: int = 0
    cameras: list[int] = field(default_factory=list)
    skipped_leds: list[int] = field(default_factory=list)
    faults: list[str] = field(default_factory=list)
    controller: dict = field(default_factory=dict)
    response: dict = field(default_factory=dict)


class CaptureSession:
    """Runs a :class:`CapturePlan` into a capture folder.

    Parameters
    ----------
    out
        The capture folder.
    controller, cameras, operator, clock
        The devices (``cameras[i]`` is the camera on trigger line
        ``plan.cameras[i]``), whoever mounts fixtures, and the session clock.
    dome
        Nominal dome geometry (written to the manifest).
    nominal_cameras
        The design's pinhole cameras, one per camera (where calibration starts).
    info
        Extra manifest entries (the sample, the simulation's settings).
    progress
        Show a progress bar (frames, images, ETA) on stderr.
    client
        A ``distributed.Client``: each light's HDR merge runs as a task on the
        cluster while the dome shoots the next one (:func:`process_light`);
        the unit is written here once all its lights are merged. Same bytes.
    """

    def __init__(self, out, controller: Controller, cameras: Sequence[Camera],
                 operator: Operator, clock: SessionClock, plan: CapturePlan, *,
                 dome: DomeGeometry, nominal_cameras: Sequence[PinholeCamera],
                 info: dict | None = None, progress: bool = False, client=None):
        if len(cameras) != len(plan.cameras):
            raise InputError(f"capture: {len(cameras)} cameras for {len(plan.cameras)} "
                             "trigger lines in the plan")
        self.out = Path(out)
        self.controller = controller
        self.cameras = dict(zip(plan.cameras, cameras, strict=True))
        self.operator = operator
        self.clock = clock
        self.plan = plan
        self.dome = dome
        self.nominal_cameras = dict(zip(plan.cameras, nominal_cameras, strict=True))
        self.info = dict(info or {})
        self.progress = progress
        self.client = client
        self._active = list(plan.cameras)
        self._exposure: dict[int, int] = {}
        # Each camera's measured response (calibration/response), applied to every
        # merge after it.
        self._linearization: dict[int, ResponseCurve] = {}
        self._bar = None
        self.started = False
        """Whether :meth:`run` got past its checks and wrote to the folder."""

    # ------------------------------------------------------------------ manifest
    def _manifest(self, start: float, done: list[dict]) -> dict:
        device = getattr(self.controller, "info", None)
        return {
            "format": FORMAT, "version": VERSION, "start": start, "plan": self.plan.to_dict(),
            "dome": self.dome.to_dict(),
            "cameras": [{"index": i, "name": cam.name, "sensor": asdict(cam.sensor),
                         "nominal": self.nominal_cameras[i].to_dict()}
                        for i, cam in self.cameras.items()],
            "controller": None if device is None else asdict(device),
            "info": self.info, "units": done,
        }

    def run(self, *, resume: bool = False) -> dict:
        """Capture every unit not yet in the folder; the final manifest.

        Raises
        ------
        InputError
            When the folder exists without ``resume``, or holds another plan.
        DeviceError
            When the devices fail in a way the session cannot work around.
        """
        done: list[dict] = []
        manifest_path = self.out / MANIFEST
        self.check_folder(self.out, resume=resume)
        if resume and not manifest_path.is_file():
            # Killed before its manifest was written: nothing was captured yet.
            resume = False
            if self.out.is_dir():
                _clear_leftovers(self.out)
        if resume:
            old = read_header(manifest_path, FORMAT, VERSION, "capture")
            plan = _as_json(self.plan.to_dict())
            if old["plan"] != plan:
                diff = sorted(k for k in plan if old["plan"].get(k) != plan[k])
                raise InputError(f"{manifest_path}: resuming needs the same plan "
                                 f"(differs in {', '.join(diff)})")
            if old.get("info", {}) != _as_json(self.info):
                raise InputError(f"{manifest_path}: resuming needs the same settings "
                                 f"(the session was started with {old.get('info')})")
            start = float(old["start"])
            for unit in self.plan.units:
                entry = self.out / unit / UNIT_ENTRY
                if entry.is_file():
                    done.append(json.loads(entry.read_text()))
            _clear_leftovers(self.out)
        else:
            self.out.mkdir(parents=True, exist_ok=True)
            start = self.clock.now()
        self.started = True
        finished = {d["unit"] for d in done}
        for d in done:
            for cam, fitted in d.get("response", {}).items():
                sensor = self.cameras[int(cam)].sensor
                self._linearization[int(cam)] = ResponseCurve.polynomial(
                    fitted["coefficients"], sensor.black_level, sensor.saturation)
        for d in done:  # cameras dropped earlier stay dropped
            self._active = [c for c in self._active if c in d["cameras"]]
        write_text_atomic(manifest_path, json.dumps(self._manifest(start, done), indent=1))
        todo = [u for u in self.plan.units if u not in finished]
        self._open_bar(todo)
        try:
            for cam in self.cameras.values():
                cam.open()
            for unit in todo:
                entry = self._capture_unit(unit, start)
                done.append(entry)
                write_text_atomic(manifest_path,
                                  json.dumps(self._manifest(start, done), indent=1))
        finally:
            for staging in self.out.glob(".staging-*"):
                shutil.rmtree(staging, ignore_errors=True)
            for cam in self.cameras.values():
                cam.close()
            if self._bar is not None:
                self._bar.close()
        return self._manifest(start, done)

    @staticmethod
    def check_folder(out, *, resume: bool = False) -> None:
        """Refuse a folder a session cannot run in, before anything is written.

        Raises
        ------
        InputError
            When ``out`` is not a folder, is not empty without ``resume``, or
            holds something other than a session (or what a session killed
            before its manifest leaves) with ``resume``.
        """
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise InputError(f"{out}: exists and is not a folder")
        if not out.is_dir():
            return
        if not resume:
            if any(out.iterdir()):
                raise InputError(f"{out}: exists and is not empty (pass --resume to "
                                 "continue a session)")
            return
        if not (out / MANIFEST).is_file() and any(not _leftover(p) for p in out.iterdir()):
            raise InputError(f"{out}: nothing to resume (no {MANIFEST}, and it is not empty)")

    def _open_bar(self, todo: list[str]) -> None:
        if not self.progress:
            return
        from tqdm import tqdm

        total = sum(self._images_in(u) for u in todo)
        self._bar = tqdm(total=total, unit="img", desc="capture", dynamic_ncols=True)

    def _images_in(self, unit: str) -> int:
        plan, cams, exps = self.plan, len(self._active), len(self.plan.exposures_us)
        if unit == "calibration/wand":
            return len(plan.wand) * cams * exps
        if unit == "calibration/board":
            return len(plan.board_poses) * cams * exps
        if unit == "calibration/response":
            return len(plan.response_exposures_us) * cams
        if unit == "calibration/white":
            return len(plan.leds) * cams * exps * plan.white_shots
        return len(plan.leds) * cams * exps

    # --------------------------------------------------------------------- units
    def _capture_unit(self, unit: str, start: float) -> dict:
        log = _UnitLog(unit)
        # Set every exposure again: the unit's commands then do not depend on the unit
        # before it, so a resumed unit's record is the uninterrupted one's.
        self._exposure.clear()
        exchanges = getattr(self.controller, "log", None)
        if exchanges is not None:
            exchanges.clear()
        if unit.startswith("frames/"):
            index = int(unit.split("/")[1])
            log.scheduled = start + index * self.plan.interval_s
            self.operator.mount("sample")
            self.clock.sleep_until(log.scheduled)
        log.started = self.clock.now()
        if self._bar is not None:
            label = unit
            if unit.startswith("frames/"):
                label = f"frame {int(unit.split('/')[1]) + 1}/{self.plan.frames}"
            self._bar.set_postfix_str(label)
        self.controller.light_off()
        if unit == "calibration/wand":
            self.operator.mount("wand")
            lights = []
            for p, position in enumerate(self.plan.wand):
                self.operator.move_wand(position)
                lights.append(self._process([self._shoot(log)], f"pos{p:03d}", mono=True))
            images = self._collect(lights)
        elif unit == "calibration/response":
            images = self._response_unit(log)
        elif unit == "calibration/board":
            self.operator.mount("board")
            lights = []
            # Unlit, the board has no corners to find: calibration goes on without it.
            if self._light_on(self.plan.calibration_led, log, " (the board's)"):
                for p, pose in enumerate(self.plan.board_poses):
                    self.operator.move_board(self.plan.board, BoardPose.from_list(pose))
                    lights.append(self._process([self._shoot(log)], f"pose{p:03d}",
                                                mono=True))
                self.controller.light_off(self.plan.calibration_led)
            images = self._collect(lights)
        else:
            fixture = {"calibration/mirror_ball": "mirror_ball",
                       "calibration/white": "white_standard"}.get(unit)
            if fixture is not None:
                self.operator.mount(fixture)
            shots = self.plan.white_shots if unit == "calibration/white" else 1
            images = self._lit_images(log, shots, mono=unit == "calibration/mirror_ball")
        log.finished = self.clock.now()
        log.cameras = list(self._active)
        log.faults = sorted(set(log.faults) | {f.text for f in self._faults()})
        if exchanges is not None:
            log.controller = _summarize(exchanges)
        self._write_unit(unit, images, asdict(log))
        return asdict(log)

    def _sensor(self, cam: int) -> SensorResponse:
        """Camera ``cam``'s sensor, with its measured response once there is one."""
        sensor = self.cameras[cam].sensor
        curve = self._linearization.get(cam)
        return sensor if curve is None else replace(sensor, linearization=curve)

    def _response_unit(self, log: _UnitLog) -> dict:
        """The white standard at every exposure of the bracket, lit by the calibration
        LED: each camera's raw frames (every s-th pixel, s so that at most 2^16 are
        kept: plenty for the fit, and a paper-scale camera's bracket stays 20 MB) and
        its response fitted from them (:func:`~pipeline.capture.hdr.fit_response`)."""
        self.operator.mount("white_standard")
        led = self.plan.calibration_led
        if not self._light_on(led, log, " (the response bracket's)"):
            return {}  # unlit, the bracket measures nothing: the cameras stay linear
        raw: dict[int, list[np.ndarray]] = {c: [] for c in self._active}
        exposures = self.plan.response_exposures_us
        for us in exposures:
            self._trigger(us, raw, log)
        self.controller.light_off(led)
        images = {}
        for cam, frames in raw.items():
            if cam not in self._active or len(frames) != len(exposures):
                continue
            h, w = frames[0].shape[:2]
            step = max(1, int(np.ceil(np.sqrt(h * w / 2**16))))
            stack = np.stack(frames)[:, ::step, ::step]
            name = self.cameras[cam].name
            try:
                curve, report = fit_response(stack, [us * 1e-6 for us in exposures],
                                             self.cameras[cam].sensor,
                                             what=f"camera {cam} ({name})")
            except InputError as exc:
                # Too small a view, a bracket that moved: the camera's frames are still
                # worth having, merged as a linear sensor's; the unit says so.
                log.faults.append(f"response not measured, taken as linear: {exc}")
            else:
                self._linearization[cam] = curve
                log.response[str(cam)] = {**report, "pixel_step": step}
            planes = stack if stack.ndim == 4 else stack[..., None]
            images[cam] = {f"t{us:08d}.{ch}" if planes.shape[-1] == 3 else f"t{us:08d}":
                           planes[k, ..., i].astype(np.float32)
                           for k, us in enumerate(exposures)
                           for i, ch in enumerate(CHANNELS[:planes.shape[-1]])}
        return images

    def _light_on(self, led: int, log: _UnitLog, what: str = "") -> bool:
        """Light ``led``; False, and the unit records it, when its lamp has failed."""
        try:
            self.controller.light_on(led)
        except ControllerError as exc:
            if exc.error != ErrorCode.LAMP_FAILED:
                raise
            log.skipped_leds.append(led)
            log.faults.append(f"lamp failed: LED {led}{what}")
            return False
        return True

    def _faults(self):
        try:
            return self.controller.faults()
        except ControllerError:
            return ()

    def _lit_images(self, log: _UnitLog, shots: int, *, mono: bool) -> dict:
        lights = []
        for led in self.plan.leds:
            if not self._light_on(led, log):
                if self._bar is not None:
                    self._bar.update(len(self._active) * len(self.plan.exposures_us) * shots)
                continue
            raw = [self._shoot(log) for _ in range(shots)]
            self.controller.light_off(led)
            lights.append(self._process(raw, led_channel(led), mono=mono))
        return self._collect(lights)

    def _process(self, shots: list[dict], name: str, *, mono: bool):
        """:func:`process_light` here, or as a task on the cluster while the dome
        goes on to the next light."""
        sensors = {cam: self._sensor(cam) for shot in shots for cam in shot}
        if self.client is None:
            return process_light(shots, sensors, name, mono)
        return self.client.submit(process_light, shots, sensors, name, mono, pure=False,
                                  retries=RETRIES)

    def _collect(self, lights: list) -> dict[int, dict[str, np.ndarray]]:
        """Every light's images (or their tasks' results), by camera."""
        if self.client is not None:
            lights = self.client.gather(lights)
        images: dict[int, dict[str, np.ndarray]] = {}
        for light in lights:
            for cam, channels in light.items():
                images.setdefault(cam, {}).update(channels)
        return images

    def _shoot(self, log: _UnitLog) -> dict[int, list[tuple[int, np.ndarray]]]:
        """Every active camera at every exposure: camera -> ``[(exposure_us, raw frame)]``
        (cameras that missed an exposure are left out)."""
        raw: dict[int, list[np.ndarray]] = {c: [] for c in self._active}
        # Alternate the exposure order so each light needs one SET_EXPOSURE less.
        order = list(self.plan.exposures_us)
        if self._exposure and next(iter(self._exposure.values())) == order[-1]:
            order.reverse()
        for us in order:
            self._trigger(us, raw, log)
        return {cam: list(zip(order, frames, strict=True)) for cam, frames in raw.items()
                if cam in self._active and len(frames) == len(order)}

    def _trigger(self, us: int, raw: dict, log: _UnitLog) -> None:
        """One exposure of every active camera; a camera that misses it gets one retry."""
        pending, attempts = list(self._active), 0
        while pending and attempts < 2:
            pending = [c for c in pending if c in self._active]
            if not pending:
                break
            if any(self._exposure.get(c) != us for c in pending):
                self._set_exposure(pending, us, log)
                pending = [c for c in pending if c in self._active]
            try:
                info = self.controller.trigger(pending)
            except ControllerError as exc:
                if exc.error != ErrorCode.CAMERA_FAILED:
                    raise
                self._drop(exc.detail, log, "camera failed")
                continue
            attempts += 1
            missed = []
            for c in pending:
                cam = self.cameras[c]
                try:
                    ok = cam.wait_for_trigger(us * 1e-6 + 2.0) == info.trigger_id
                    frame = cam.read_frame()
                except DeviceError:
                    ok = False
                if not ok:
                    missed.append(c)
                    continue
                raw[c].append(frame)
                log.images += 1
            if self._bar is not None:
                self._bar.update(len(pending) - len(missed))
            pending = missed
        for c in pending:
            self._drop(c, log, "no frame after two triggers")
        if not self._active:
            raise DeviceError("capture: every camera has failed")

    def _set_exposure(self, cams: list[int], us: int, log: _UnitLog) -> None:
        while True:
            if not cams:
                raise DeviceError("capture: every camera has failed")
            try:
                self.controller.set_exposure(cams, us)
                break
            except ControllerError as exc:
                if exc.error != ErrorCode.CAMERA_FAILED:
                    raise
                self._drop(exc.detail, log, "camera failed")
                cams = [c for c in cams if c != exc.detail]
        for c in cams:
            self.cameras[c].set_exposure(us * 1e-6)
            self._exposure[c] = us

    def _drop(self, camera: int, log: _UnitLog, why: str) -> None:
        if camera in self._active:
            self._active.remove(camera)
            log.faults.append(f"{why}: camera {camera}")

    def _write_unit(self, unit: str, images: dict, entry: dict) -> None:
        with staging_dir(self.out, f".staging-{unit.replace('/', '-')}-") as staging:
            for cam, channels in sorted(images.items()):
                write_exr(staging / camera_file(cam), channels, compression="piz",
                          attributes={"staf:unit": unit, "staf:camera": self.cameras[cam].name})
            (staging / UNIT_ENTRY).write_text(json.dumps(entry, indent=1) + "\n")
            target = self.out / unit
            target.parent.mkdir(parents=True, exist_ok=True)
            with interrupts.deferred():  # a unit is in whole or not at all
                os.replace(staging, target)


HALF_MAX = 65504.0


def process_light(shots: list[dict], sensors: dict, name: str, mono: bool
                  ) -> dict[int, dict[str, np.ndarray]]:
    """The stored images of one light (an LED, a wand position) from its raw frames.

    Each camera's exposures of each shot are HDR-merged (saturated pixels:
    NaN), its shots averaged, and the result held as stored
    (:func:`_storage`).

    Parameters
    ----------
    shots
        Per shot, camera -> ``[(exposure_us, raw frame), ...]`` (digital numbers).
    sensors
        Camera -> its :class:`~pipeline.capture.hdr.SensorResponse`.
    name
        The channel (``mono``: the grey image) or channel prefix (``name.R``
        ...) of this light.

    Returns
    -------
    dict
        Camera -> channel name -> ``(H, W)`` half or float32 image.
    """
    merged: dict[int, list[np.ndarray]] = {}
    for shot in shots:
        for cam, pairs in shot.items():
            pairs = sorted(pairs, key=lambda pair: pair[0])
            hdr = merge_exposures([f for _, f in pairs], [t * 1e-6 for t, _ in pairs],
                                  sensors[cam])
            radiance = np.where(hdr.saturated, np.nan, hdr.radiance)
            merged.setdefault(cam, []).append(
                radiance if radiance.ndim == 3 else np.repeat(radiance[..., None], 3, -1))
    images = {}
    for cam, hdrs in merged.items():
        hdr = np.mean(hdrs, axis=0) if len(hdrs) > 1 else hdrs[0]
        if mono:
            images[cam] = {name: _storage(hdr.mean(axis=-1))}
        else:
            hdr = _storage(hdr)
            images[cam] = {f"{name}.{ch}": hdr[..., k] for k, ch in enumerate(CHANNELS)}
    return images


def _storage(image: np.ndarray) -> np.ndarray:
    """``image`` as stored: half float when its finite values fit (they usually do, in
    the sensor's units), float32 otherwise. Holding it so halves a frame's memory."""
    finite = image[np.isfinite(image)]
    if finite.size and np.abs(finite).max() >= HALF_MAX:
        return image.astype(np.float32)
    return image.astype(np.float16)


def _as_json(data):
    """``data`` as it reads back from JSON (tuples become lists)."""
    return json.loads(json.dumps(data))


def _summarize(exchanges) -> dict:
    """The controller's exchanges of one unit, in brief, with every troubled one in full.

    ``retries`` counts the frames resent (every try after the first),
    ``retries_by_kind`` says why (``timeout``, ``damaged reply``, ``incomplete
    reply``, ``bad CRC``, ``busy`` ...), ``events`` counts what went wrong
    (a command's last failure included, which was not followed by a resend).
    """
    events: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    troubled = []
    retries = ignored = 0
    for ex in exchanges:
        resent = getattr(ex, "resent", None)
        if resent is None:  # a driver that does not say why: count the tries
            resent = ["unknown"] * max(ex.tries - 1, 0)
        retries += len(resent)
        kinds.update(resent)
        ignored += ex.ignored_frames
        for e in ex.events:
            events[e.split(" ")[0] if e.startswith("busy") else e] += 1
        if ex.events or ex.outcome != "ok":
            troubled.append(ex.to_dict())
    return {"exchanges": len(exchanges), "retries": retries,
            "retries_by_kind": dict(sorted(kinds.items())), "ignored_frames": ignored,
            "events": dict(sorted(events.items())), "troubled": troubled[:100]}


def units_done(out: str | os.PathLike) -> tuple[int, int]:
    """``(complete units, units planned)`` of the session in ``out`` (``(0, 0)`` when it
    has no manifest yet): what a resume would find."""
    out = Path(out)
    try:
        plan = CapturePlan.from_dict(json.loads((out / MANIFEST).read_text())["plan"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0, 0
    units = plan.units
    return sum((out / u / UNIT_ENTRY).is_file() for u in units), len(units)


def retry_totals(units: Sequence[dict]) -> dict:
    """The frames a session resent, summed over its units' entries.

    Parameters
    ----------
    units
        The ``units`` of a capture manifest (``unit.json`` entries).

    Returns
    -------
    dict
        ``{"retries": n, "retries_by_kind": {kind: n}, "exchanges": n}``.
    """
    kinds: Counter[str] = Counter()
    retries = exchanges = 0
    for unit in units:
        ctl = unit.get("controller") or {}
        retries += int(ctl.get("retries", 0))
        exchanges += int(ctl.get("exchanges", 0))
        kinds.update(ctl.get("retries_by_kind", {}))
    return {"retries": retries, "retries_by_kind": dict(sorted(kinds.items())),
            "exchanges": exchanges}


def _leftover(path: Path) -> bool:
    """Whether ``path`` in a capture folder is what a killed session leaves behind: a
    unit's staging folder, or the temporary file of a manifest write."""
    name = path.name
    return name.startswith(".staging-") or name.startswith(f".{Path(MANIFEST).stem}.tmp")


def _clear_leftovers(out: Path) -> None:
    """Remove what a killed session left in ``out`` (one session writes a folder)."""
    for item in out.iterdir():
        if not _leftover(item):
            continue
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        else:
            item.unlink(missing_ok=True)

