"""The message types every CloudEdge process exchanges.

Each message is a frozen dataclass validated in `__post_init__` (so a message that exists is a
valid message, whether built locally or decoded from the wire). `common.codec` turns them into
bytes and back. Conventions:

- `robot_id` names the robot the message is about; it is also a key-expression chunk, so it is
  limited to `[A-Za-z0-9_.-]{1,64}` (see `ID_PATTERN`).
- `seq` is the sender's per-stream sequence number, `stamp_ns` the sender's stamp (integer ns
  since the Unix epoch on the sender's Zenoh HLC, `common.clock`). A frame's `stamp_ns` is its
  capture time; every later message carries the capture stamp of the frame it derives from.
- Arrays are little-endian, C-contiguous and finite. Arrays passed in with another float dtype
  are converted to the declared one; decoding demands the declared dtype exactly.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Union

import numpy as np

from common.arrays import require_finite
from common.errors import WireValueError

ID_PATTERN = re.compile(r"[A-Za-z0-9_.-]{1,64}")
PROPRIO_DIM = 8  # proprioception vector length carried by every frame
MAX_TEXT_CHARS = 4096  # instructions and other free text
MAX_MAP_ENTRIES = 256  # telemetry values / control params
MAX_MAP_KEY_CHARS = 128
MAX_ACTION_DIM = 64
MAX_ACTION_STEPS = 1024
MAX_JOINTS = 64
_INT63 = 2**63 - 1
_JPEG_SOI = b"\xff\xd8"
_DTYPES = {name: np.dtype(name) for name in ("<f2", "<f4", "<f8")}
_JPEG_EOI = b"\xff\xd9"

Scalar = Union[bool, int, float, str]


class MessageKind(enum.IntEnum):
    """Message kind byte of the wire header."""

    FRAME = 1
    FEATURE = 2
    ACTION = 3
    ROBOT_STATE = 4
    TELEMETRY = 5
    CONTROL = 6


class ControlCommand(str, enum.Enum):
    """What a control message asks the edge to do."""

    EPISODE_START = "episode_start"  # begin `episode_id` with `instruction`
    EPISODE_STOP = "episode_stop"  # end the running episode
    INSTRUCTION = "instruction"  # change the instruction mid-episode
    SHUTDOWN = "shutdown"  # stop the process cleanly


# -- field validators (raise WireValueError naming the field) ------------------------------


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _int(obj: object, name: str, *, low: int = 0, high: int = _INT63) -> None:
    value = getattr(obj, name)
    if type(value) is int:  # the common case: nothing to convert
        if not low <= value <= high:
            raise WireValueError(f"{name} must be in [{low}, {high}], got {value}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise WireValueError(f"{name} must be an int, got {type(value).__name__}")
    value = int(value)
    if not low <= value <= high:
        raise WireValueError(f"{name} must be in [{low}, {high}], got {value}")
    _set(obj, name, value)


def _text(obj: object, name: str, *, max_chars: int = MAX_TEXT_CHARS) -> None:
    value = getattr(obj, name)
    if not isinstance(value, str):
        raise WireValueError(f"{name} must be a str, got {type(value).__name__}")
    if len(value) > max_chars:
        raise WireValueError(f"{name} has {len(value)} characters, at most {max_chars} allowed")


_KNOWN_IDS: set[str] = set()  # ids already validated (robot/episode ids repeat every message)
_MAX_KNOWN_IDS = 4096


def _ident(obj: object, name: str, *, allow_empty: bool = False) -> None:
    value = getattr(obj, name)
    if type(value) is str and value in _KNOWN_IDS:
        return
    if not isinstance(value, str):
        raise WireValueError(f"{name} must be a str, got {type(value).__name__}")
    if allow_empty and value == "":
        return
    if not ID_PATTERN.fullmatch(value):
        raise WireValueError(f"{name} {value!r} must match {ID_PATTERN.pattern}")
    if type(value) is str and len(_KNOWN_IDS) < _MAX_KNOWN_IDS:
        _KNOWN_IDS.add(value)


def _float(obj: object, name: str, *, low: float = -math.inf, high: float = math.inf) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise WireValueError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or not low <= value <= high:
        raise WireValueError(f"{name} must be finite and in [{low}, {high}], got {value}")
    _set(obj, name, value)


def _jpeg(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if isinstance(value, (bytearray, memoryview)):
        value = bytes(value)
        _set(obj, name, value)
    if not isinstance(value, bytes):
        raise WireValueError(f"{name} must be JPEG bytes, got {type(value).__name__}")
    if len(value) < 4 or not value.startswith(_JPEG_SOI) or not value.endswith(_JPEG_EOI):
        raise WireValueError(f"{name} is not a JPEG (needs SOI ffd8 … EOI ffd9, {len(value)} bytes)")


def _array(
    obj: object, name: str, dtype: str, *, ndims: tuple[int, ...], shape: tuple[int, ...] | None = None,
    max_dims: tuple[int, ...] | None = None,
) -> None:
    value = original = getattr(obj, name)
    if type(value) is not np.ndarray:
        try:
            value = np.asarray(value)
        except Exception as exc:
            raise WireValueError(f"{name} must be an array: {exc}") from exc
    want_dtype = _DTYPES[dtype]
    if value.dtype is not want_dtype and value.dtype != want_dtype:  # builtin dtypes are singletons
        if value.dtype.kind not in "fiub":
            raise WireValueError(f"{name} must be numeric, got dtype {value.dtype}")
        with np.errstate(over="ignore", invalid="ignore"):  # overflow becomes inf, refused below
            value = value.astype(want_dtype)
    if value.ndim not in ndims:
        raise WireValueError(f"{name} must have {' or '.join(map(str, ndims))} dimension(s), got shape {value.shape}")
    if shape is not None and value.shape != shape:
        raise WireValueError(f"{name} must have shape {shape}, got {value.shape}")
    if max_dims is not None and any(got > top or got == 0 for got, top in zip(value.shape, max_dims)):
        raise WireValueError(f"{name} shape {value.shape} must be non-empty and within {max_dims}")
    if not value.flags.c_contiguous:
        value = np.asarray(value, order="C")
    require_finite(name, value)
    if value is not original:
        _set(obj, name, value)


def _scalar_map(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if not isinstance(value, dict):
        raise WireValueError(f"{name} must be a dict, got {type(value).__name__}")
    if len(value) > MAX_MAP_ENTRIES:
        raise WireValueError(f"{name} has {len(value)} entries, at most {MAX_MAP_ENTRIES} allowed")
    clean: dict[str, Scalar] = {}
    for key, item in value.items():
        if not isinstance(key, str) or not 0 < len(key) <= MAX_MAP_KEY_CHARS:
            raise WireValueError(f"{name} keys must be non-empty str of ≤ {MAX_MAP_KEY_CHARS} chars, got {key!r}")
        if isinstance(item, (bool, np.bool_)):
            clean[key] = bool(item)
        elif isinstance(item, (int, np.integer)):
            if not -_INT63 - 1 <= int(item) <= _INT63:
                raise WireValueError(f"{name}[{key!r}] is out of the int64 range")
            clean[key] = int(item)
        elif isinstance(item, (float, np.floating)):
            if not math.isfinite(item):
                raise WireValueError(f"{name}[{key!r}] is not finite")
            clean[key] = float(item)
        elif isinstance(item, str):
            if len(item) > MAX_TEXT_CHARS:
                raise WireValueError(f"{name}[{key!r}] is longer than {MAX_TEXT_CHARS} characters")
            clean[key] = item
        else:
            raise WireValueError(f"{name}[{key!r}] must be bool, int, float or str, got {type(item).__name__}")
    _set(obj, name, clean)


def _eq(a: object, b: object) -> bool:
    """Field-wise equality treating arrays by dtype, shape and bytes."""
    if type(a) is not type(b):
        return False
    for f in fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()):
                return False
        elif x != y:
            return False
    return True


# -- messages --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera pair + proprioception captured by the edge (edge → cloud)."""

    KIND: ClassVar[MessageKind] = MessageKind.FRAME
    ARRAYS: ClassVar[dict[str, str]] = {"proprio": "<f4"}
    BLOBS: ClassVar[tuple[str, ...]] = ("agent_jpeg", "wrist_jpeg")

    robot_id: str  # robot the frame belongs to
    episode_id: str  # running episode ("" between episodes)
    seq: int  # per-robot frame counter
    stamp_ns: int  # capture time, HLC ns since the Unix epoch
    agent_jpeg: bytes  # agent-view camera, JPEG
    wrist_jpeg: bytes  # wrist camera, JPEG
    proprio: np.ndarray  # float32 (PROPRIO_DIM,)
    instruction: str  # language instruction in force
    instruction_id: str = ""  # stable id of that instruction ("" = none)

    def __post_init__(self) -> None:
        _ident(self, "robot_id")
        _ident(self, "episode_id", allow_empty=True)
        _int(self, "seq")
        _int(self, "stamp_ns")
        _jpeg(self, "agent_jpeg")
        _jpeg(self, "wrist_jpeg")
        _array(self, "proprio", "<f4", ndims=(1,), shape=(PROPRIO_DIM,))
        _text(self, "instruction")
        _ident(self, "instruction_id", allow_empty=True)

    __eq__ = _eq

    @property
    def capture_ns(self) -> int:
        return self.stamp_ns


@dataclass(frozen=True, eq=False)
class Feature:
    """Planning feature h ∈ R^{L×D} computed by the cloud from one frame (cloud → edge)."""

    KIND: ClassVar[MessageKind] = MessageKind.FEATURE
    ARRAYS: ClassVar[dict[str, str]] = {"features": "<f2"}
    BLOBS: ClassVar[tuple[str, ...]] = ()

    robot_id: str  # robot whose frame this was computed from
    episode_id: str  # that frame's episode
    seq: int  # cloud's per-robot feature counter
    stamp_ns: int  # cloud publish time, HLC ns
    source_seq: int  # seq of the source frame
    source_capture_ns: int  # capture stamp of the source frame (the edge's clock)
    features: np.ndarray  # float16 (L, D)
    model_version: str  # backbone/checkpoint identifier
    queue_ns: int  # time the frame waited in the cloud before inference
    inference_ns: int  # backbone forward time for the batch
    instruction_id: str = ""  # instruction the feature was computed for
    server_id: str = ""  # cloud server that produced it

    def __post_init__(self) -> None:
        _ident(self, "robot_id")
        _ident(self, "episode_id", allow_empty=True)
        for name in ("seq", "stamp_ns", "source_seq", "source_capture_ns", "queue_ns", "inference_ns"):
            _int(self, name)
        _array(self, "features", "<f2", ndims=(2,), max_dims=(4096, 65536))
        _text(self, "model_version", max_chars=256)
        _ident(self, "instruction_id", allow_empty=True)
        _ident(self, "server_id", allow_empty=True)

    __eq__ = _eq


@dataclass(frozen=True, eq=False)
class Action:
    """An action (A,) or action chunk (T, A) the edge executed or a head produced."""

    KIND: ClassVar[MessageKind] = MessageKind.ACTION
    ARRAYS: ClassVar[dict[str, str]] = {"actions": "<f4"}
    BLOBS: ClassVar[tuple[str, ...]] = ()

    robot_id: str
    episode_id: str
    seq: int  # per-robot action counter (= control tick)
    stamp_ns: int  # when the action was computed, HLC ns
    actions: np.ndarray  # float32 (A,) or (T, A)
    source_seq: int = -1  # seq of the frame behind the feature used (-1 = none, e.g. fallback)
    source_capture_ns: int = 0  # capture stamp of that frame (0 = none)

    def __post_init__(self) -> None:
        _ident(self, "robot_id")
        _ident(self, "episode_id", allow_empty=True)
        _int(self, "seq")
        _int(self, "stamp_ns")
        _array(self, "actions", "<f4", ndims=(1, 2))
        limits = (MAX_ACTION_STEPS, MAX_ACTION_DIM)[-self.actions.ndim :]
        if any(got == 0 or got > top for got, top in zip(self.actions.shape, limits)):
            raise WireValueError(f"actions shape {self.actions.shape} must be non-empty and within {limits}")
        _int(self, "source_seq", low=-1)
        _int(self, "source_capture_ns")

    __eq__ = _eq


@dataclass(frozen=True, eq=False)
class RobotState:
    """Measured robot state (edge → anyone listening)."""

    KIND: ClassVar[MessageKind] = MessageKind.ROBOT_STATE
    ARRAYS: ClassVar[dict[str, str]] = {
        "joint_positions": "<f8", "joint_velocities": "<f8", "ee_position": "<f8", "ee_quaternion": "<f8",
    }
    BLOBS: ClassVar[tuple[str, ...]] = ()

    robot_id: str
    episode_id: str
    seq: int
    stamp_ns: int
    joint_positions: np.ndarray  # float64 (n,), rad
    joint_velocities: np.ndarray  # float64 (n,), rad/s
    ee_position: np.ndarray  # float64 (3,), m, world frame
    ee_quaternion: np.ndarray  # float64 (4,), w x y z, world frame
    gripper_width_m: float  # finger opening, m

    def __post_init__(self) -> None:
        _ident(self, "robot_id")
        _ident(self, "episode_id", allow_empty=True)
        _int(self, "seq")
        _int(self, "stamp_ns")
        _array(self, "joint_positions", "<f8", ndims=(1,), max_dims=(MAX_JOINTS,))
        _array(self, "joint_velocities", "<f8", ndims=(1,), max_dims=(MAX_JOINTS,))
        if self.joint_velocities.shape != self.joint_positions.shape:
            raise WireValueError("joint_velocities must have the shape of joint_positions")
        _array(self, "ee_position", "<f8", ndims=(1,), shape=(3,))
        _array(self, "ee_quaternion", "<f8", ndims=(1,), shape=(4,))
        _float(self, "gripper_width_m", low=0.0)

    __eq__ = _eq


@dataclass(frozen=True, eq=False)
class Telemetry:
    """Named scalar values a process reports (loop timing, feature age, mode, drops...)."""

    KIND: ClassVar[MessageKind] = MessageKind.TELEMETRY
    ARRAYS: ClassVar[dict[str, str]] = {}
    BLOBS: ClassVar[tuple[str, ...]] = ()

    robot_id: str  # robot it concerns (a server uses its own id)
    seq: int
    stamp_ns: int
    source: str  # reporting component, e.g. "edge", "cloud", "netem"
    values: dict[str, Scalar] = field(default_factory=dict)  # name -> bool/int/float/str

    def __post_init__(self) -> None:
        _ident(self, "robot_id")
        _int(self, "seq")
        _int(self, "stamp_ns")
        _ident(self, "source")
        _scalar_map(self, "values")

    __eq__ = _eq


@dataclass(frozen=True, eq=False)
class Control:
    """A command to the edge: start/stop an episode, change the instruction, shut down."""

    KIND: ClassVar[MessageKind] = MessageKind.CONTROL
    ARRAYS: ClassVar[dict[str, str]] = {}
    BLOBS: ClassVar[tuple[str, ...]] = ()

    robot_id: str
    seq: int
    stamp_ns: int
    command: str  # a ControlCommand value
    episode_id: str = ""
    instruction: str = ""
    instruction_id: str = ""
    params: dict[str, Scalar] = field(default_factory=dict)  # e.g. {"task": "...", "seed": 3}

    def __post_init__(self) -> None:
        _ident(self, "robot_id")
        _int(self, "seq")
        _int(self, "stamp_ns")
        command = self.command.value if isinstance(self.command, ControlCommand) else self.command
        if command not in {c.value for c in ControlCommand}:
            raise WireValueError(
                f"command {command!r} is not valid; valid commands: {', '.join(c.value for c in ControlCommand)}"
            )
        _set(self, "command", command)
        _ident(self, "episode_id", allow_empty=True)
        _text(self, "instruction")
        _ident(self, "instruction_id", allow_empty=True)
        _scalar_map(self, "params")
        if command == ControlCommand.EPISODE_START.value and not self.episode_id:
            raise WireValueError("episode_start needs an episode_id")

    __eq__ = _eq


Message = Union[Frame, Feature, Action, RobotState, Telemetry, Control]
MESSAGE_TYPES: dict[MessageKind, type] = {
    cls.KIND: cls for cls in (Frame, Feature, Action, RobotState, Telemetry, Control)
}


def to_log_dict(message: Message) -> dict[str, Any]:
    """JSON-able view of a message for logs: arrays as lists, blobs as their byte counts."""
    out: dict[str, Any] = {"kind": message.KIND.name.lower()}
    for f in fields(message):  # type: ignore[arg-type]
        value = getattr(message, f.name)
        if f.name in message.BLOBS:
            out[f.name + "_bytes"] = len(value)
        elif isinstance(value, np.ndarray):
            out[f.name] = value.tolist()
        else:
            out[f.name] = value
    return out
