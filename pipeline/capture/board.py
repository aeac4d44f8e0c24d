"""The ChArUco calibration board: its design, its poses, and finding its corners.

A ChArUco board is a chessboard whose white squares hold ArUco markers. The
markers say which part of the board a camera sees, so a view that holds only
part of the board still names every chessboard corner in it; the corners,
where two black squares touch, are found to a small fraction of a pixel.
OpenCV's contrib ``aruco`` module draws such boards (:meth:`BoardSpec.image`,
what one prints) and detects them (:func:`detect_corners`).

Board coordinates: metres, origin at the board's top-left chessboard corner
(OpenCV's), x along the squares' rows, y down the columns, z into the board;
a corner's position is ``pose.rotation @ (x, y, 0) + pose.translation`` in the
dome frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np

from ..core.errors import InputError
from ..core.geometry import rotation_exp

#: The marker dictionaries a board may use (OpenCV's names, 4x4 bits: the largest
#: bits for a given marker size, which small camera images need).
DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000")


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board as printed.

    Attributes
    ----------
    squares
        ``(columns, rows)`` of chessboard squares.
    square_m, marker_m
        Side of a square and of the marker inside a white square (metres). The
        margin between a marker and its square's corners is what keeps the corner
        finder's window on the corner; 0.6 of the square leaves it a fifth of a
        square on each side.
    dictionary
        The ArUco dictionary of the markers (one of :data:`DICTIONARIES`).
    """

    squares: tuple[int, int] = (6, 5)
    square_m: float = 0.03
    marker_m: float = 0.018
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        cols, rows = self.squares
        if cols < 3 or rows < 3:
            raise InputError(f"ChArUco board: needs at least 3x3 squares, got {cols}x{rows}")
        if not 0 < self.marker_m < self.square_m:
            raise InputError(f"ChArUco board: the marker ({self.marker_m} m) must be smaller "
                             f"than the square ({self.square_m} m)")
        if self.dictionary not in DICTIONARIES:
            raise InputError(f"ChArUco board: unknown dictionary {self.dictionary!r} "
                             f"(one of {', '.join(DICTIONARIES)})")
        markers = (cols * rows) // 2
        if markers > int(self.dictionary.rsplit("_", 1)[1]):
            raise InputError(f"ChArUco board: {markers} markers do not fit "
                             f"{self.dictionary}")

    @property
    def size_m(self) -> tuple[float, float]:
        """``(width, height)`` of the squares' area."""
        return self.squares[0] * self.square_m, self.squares[1] * self.square_m

    @cached_property
    def cv_board(self):
        """The ``cv2.aruco.CharucoBoard``."""
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, dictionary)

    @cached_property
    def corners(self) -> np.ndarray:
        """``(K, 3)`` chessboard corners in board coordinates, by OpenCV's corner id."""
        return np.asarray(self.cv_board.getChessboardCorners(), np.float64)

    def image(self, pixels_per_square: int) -> np.ndarray:
        """``(rows, columns)`` float32 reflectance pattern as printed (0 black, 1 white),
        ``pixels_per_square`` pixels to a square; row 0 at board y = 0."""
        cols, rows = self.squares
        size = (cols * pixels_per_square, rows * pixels_per_square)
        return self.cv_board.generateImage(size, marginSize=0, borderBits=1).astype(
            np.float32) / 255

    def to_dict(self) -> dict:
        d = asdict(self)
        d["squares"] = list(self.squares)
        return d

    @classmethod
    def from_dict(cls, d: dict, what: str = "ChArUco board") -> BoardSpec:
        try:
            return cls(tuple(int(v) for v in d["squares"]), float(d["square_m"]),
                       float(d["marker_m"]), str(d["dictionary"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{what}: malformed ({exc!r})") from None


@dataclass(frozen=True)
class BoardPose:
    """Where a board lies: ``rotation`` ``(3, 3)`` board-to-dome, ``translation`` ``(3,)``
    the board origin in the dome frame (metres)."""

    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def facing(cls, board: BoardSpec, center, tilt_deg: float = 0.0, azimuth_deg: float = 0.0,
               spin_deg: float = 0.0) -> BoardPose:
        """The board's centre at ``center``, its face up (towards +z) tilted by
        ``tilt_deg`` towards the azimuth ``azimuth_deg`` (from +x towards +y), spun by
        ``spin_deg`` about its normal."""
        # Flat and face up: board x along +x, board y along -y, board z (into it) -z.
        flat = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        az = np.radians(azimuth_deg)
        # Tilting the face towards the azimuth turns it about the horizontal axis
        # perpendicular to that azimuth.
        axis = np.array([-np.sin(az), np.cos(az), 0.0])
        rotation = rotation_exp(axis * np.radians(tilt_deg)) @ flat @ rotation_exp(
            np.array([0.0, 0.0, np.radians(spin_deg)]))
        w, h = board.size_m
        center = np.asarray(center, np.float64)
        return cls(rotation, center - rotation @ np.array([w / 2, h / 2, 0.0]))

    def points(self, local: np.ndarray) -> np.ndarray:
        """``(N, 3)`` board coordinates -> dome frame."""
        return np.asarray(local, np.float64) @ self.rotation.T + self.translation

    def to_list(self) -> list[float]:
        """``[r00, r01, ..., r22, tx, ty, tz]``."""
        return [*np.asarray(self.rotation).ravel().tolist(),
                *np.asarray(self.translation).tolist()]

    @classmethod
    def from_list(cls, values, what: str = "board pose") -> BoardPose:
        v = np.asarray(values, np.float64)
        if v.shape != (12,) or not np.isfinite(v).all():
            raise InputError(f"{what}: expected 12 finite numbers (rotation, translation)")
        return cls(v[:9].reshape(3, 3), v[9:].copy())


def board_poses(board: BoardSpec, dome_azimuths_deg=(), *, shift_m: float = 0.03):
    """The poses an operator is asked to put the board in: flat at the centre and
    shifted four ways (the views' edges and corners), then tilted 45 degrees towards
    each of ``dome_azimuths_deg`` (the low cameras', which see a flat board too
    obliquely to find its markers) and 25 degrees half-way between them."""
    poses = [BoardPose.facing(board, (0.0, 0.0, 0.0))]
    poses += [BoardPose.facing(board, (sx * shift_m, sy * shift_m, 0.0), spin_deg=10.0 * sx)
              for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    az = sorted(float(a) % 360 for a in dome_azimuths_deg)
    poses += [BoardPose.facing(board, (0.0, 0.0, 0.02), 45.0, a) for a in az]
    mid = [(a + b + (360 if b <= a else 0)) / 2 % 360 for a, b in zip(az, az[1:] + az[:1],
                                                                          strict=True)]
    poses += [BoardPose.facing(board, (0.0, 0.0, 0.01), 25.0, a) for a in mid]
    return poses


def detect_corners(image: np.ndarray, board: BoardSpec, *, min_corners: int = 6):
    """The board's chessboard corners in one camera image.

    Parameters
    ----------
    image
        ``(H, W)`` linear image (e.g. merged radiance; NaN where unusable).
    min_corners
        Fewer corners than this count as no view (a pose from so few is not determined).

    Returns
    -------
    ``(ids, uv)``: ``(N,)`` int corner ids (rows of :attr:`BoardSpec.corners`) and
    ``(N, 2)`` float64 pixel coordinates (pixel centres at integer + 0.5), or ``None``.
    """

    image = np.asarray(image, np.float64)
    finite = np.isfinite(image)
    if not finite.any():
        return None
    # 8 bits for the detector: the 99.5th percentile as white, so a few hot pixels
    # (a highlight on the board) do not darken the rest.
    white = np.percentile(image[finite], 99.5)
    if not white > 0:
        return None
    gray = np.clip(np.where(finite, image, 0.0) / white * 255.0, 0, 255).astype(np.uint8)
    corners, ids, _, _ = _detector(board).detectBoard(gray)
    if ids is None or len(ids) < min_corners:
        return None
    # OpenCV's pixel centres are at integers, ours at integer + 0.5.
    return ids[:, 0].astype(np.int64), corners[:, 0].astype(np.float64) + 0.5


_DETECTORS: dict[BoardSpec, object] = {}


def _detector(board: BoardSpec):
    import cv2

    if board not in _DETECTORS:
        _DETECTORS[board] = cv2.aruco.CharucoDetector(board.cv_board)
    return _DETECTORS[board]
