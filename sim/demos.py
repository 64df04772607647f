"""Demonstration files: one MCAP per expert episode, and a loader returning training arrays.

Layout of a demo directory (written by `cloudedge demos`):

    <out>/<task name>/seed_<seed:06d>.mcap

Each file holds, per control step t = 0..T-1 (log/publish time = t * 50 ms of sim time,
sequence = t):

| topic        | kind    | content                                                        |
|--------------|---------|----------------------------------------------------------------|
| `agentview`  | image   | JPEG of the agent-view camera, observation at step t (RGB 128²) |
| `wrist`      | image   | JPEG of the wrist camera, same instant                          |
| `proprio`    | ndarray | float32 (8,): ee_pos_m (3), ee_rotvec (3), finger_pos_m (2)      |
| `action`     | ndarray | float32 (7,): the normalised action the expert commanded after observation t (executed as is, or perturbed: DART) |
| `action_chunk` | ndarray | float32 (H, 7), only in files recorded with a chunk horizon H: the actions the clean expert takes from the state of step t on (row 0 = `action`) |

and one metadata record `episode` with string values: format_version, task_id, suite,
instruction, seed, steps, success, control_hz, jpeg_quality, image_size_px, action_noise
(std of the AR(1) DART noise on the executed actions, "0.0" for clean demos; absent in older
files), perturbation (JSON of the perturbation, "" for none; absent in older files),
chunk_horizon (H, "0" without `action_chunk`; absent in older files), perturbed_steps (steps
whose executed action the perturbation changed) and expert_config (JSON of the expert's settings
that differ from the defaults, "" for none); the last two are absent in older files.
Only successful expert episodes are written.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.chunks import chunk_window
from common.errors import WireValueError
from common.jpeg import decode_jpeg
from sim.errors import DemoFormatError
from sim.jpeg_frames import JpegFrames, JpegFramesBuilder

logger = logging.getLogger(__name__)

DEMO_FORMAT_VERSION = "1"
EPISODE_METADATA = "episode"
TOPIC_AGENTVIEW = "agentview"
TOPIC_WRIST = "wrist"
TOPIC_PROPRIO = "proprio"
TOPIC_ACTION = "action"
TOPIC_ACTION_CHUNK = "action_chunk"
@dataclass(frozen=True)
class EpisodeRecord:
    """One episode held in memory before it is written (images already JPEG)."""

    task_id: str
    instruction: str
    seed: int
    control_hz: float
    agentview_jpeg: list[bytes]
    wrist_jpeg: list[bytes]
    proprio: np.ndarray  # (T, 8) float32
    actions: np.ndarray  # (T, 7) float32
    success: bool
    jpeg_quality: int
    image_size_px: int
    action_noise: float = 0.0  # std of the AR(1) DART noise on the executed actions (labels are clean)
    perturbation: str = ""  # JSON description of the executed-action perturbation, "" for none
    action_chunks: np.ndarray | None = None  # (T, H, 7) float32 clean-expert chunk per step, or None
    perturbed_steps: int = 0  # steps whose executed action the perturbation changed
    expert_config: str = ""  # JSON of the ExpertConfig fields that differ from the defaults, "" for none

    def __post_init__(self) -> None:
        steps = len(self.actions)
        if not (len(self.agentview_jpeg) == len(self.wrist_jpeg) == len(self.proprio) == steps):
            raise DemoFormatError("EpisodeRecord streams must all have one entry per step")
        if self.proprio.shape != (steps, 8) or self.actions.shape != (steps, 7):
            raise DemoFormatError(f"bad shapes: proprio {self.proprio.shape}, actions {self.actions.shape}")
        if self.action_chunks is not None and (self.action_chunks.ndim != 3 or len(self.action_chunks) != steps
                                               or self.action_chunks.shape[2] != 7 or self.action_chunks.shape[1] < 1):
            raise DemoFormatError(f"bad shape: action_chunks {self.action_chunks.shape}, expected ({steps}, H, 7)")

    @property
    def chunk_horizon(self) -> int:
        return 0 if self.action_chunks is None else int(self.action_chunks.shape[1])


def episode_path(out_dir: str | os.PathLike[str], task_id: str, seed: int) -> Path:
    name = task_id.split("/", 1)[1]
    return Path(out_dir) / name / f"seed_{seed:06d}.mcap"


def write_episode(path: str | os.PathLike[str], episode: EpisodeRecord) -> Path:
    """Write one episode as MCAP (atomically: a temporary name, renamed when complete)."""
    from common.mcap_log import McapLogWriter

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    period_ns = int(round(1e9 / episode.control_hz))
    metadata = {
        EPISODE_METADATA: {
            "format_version": DEMO_FORMAT_VERSION,
            "task_id": episode.task_id,
            "suite": episode.task_id.split("/", 1)[0],
            "instruction": episode.instruction,
            "seed": str(episode.seed),
            "steps": str(len(episode.actions)),
            "success": "true" if episode.success else "false",
            "control_hz": repr(float(episode.control_hz)),
            "jpeg_quality": str(episode.jpeg_quality),
            "image_size_px": str(episode.image_size_px),
            "action_noise": repr(float(episode.action_noise)),
            "perturbation": episode.perturbation,
            "chunk_horizon": str(episode.chunk_horizon),
            "perturbed_steps": str(episode.perturbed_steps),
            "expert_config": episode.expert_config,
        }
    }
    with McapLogWriter(tmp, metadata=metadata, flush_interval_s=5.0) as writer:
        for t in range(len(episode.actions)):
            stamp = dict(log_time_ns=t * period_ns, publish_time_ns=t * period_ns, sequence=t)
            writer.write_image(TOPIC_AGENTVIEW, episode.agentview_jpeg[t], frame_id="agentview", **stamp)
            writer.write_image(TOPIC_WRIST, episode.wrist_jpeg[t], frame_id="wrist", **stamp)
            writer.write_ndarray(TOPIC_PROPRIO, episode.proprio[t].astype(np.float32), **stamp)
            writer.write_ndarray(TOPIC_ACTION, episode.actions[t].astype(np.float32), **stamp)
            if episode.action_chunks is not None:
                writer.write_ndarray(TOPIC_ACTION_CHUNK, episode.action_chunks[t].astype(np.float32), **stamp)
    os.replace(tmp, path)
    return path


@dataclass(frozen=True)
class DemoArrays:
    """All steps of all loaded episodes, concatenated (N steps in total)."""

    agentview: np.ndarray | JpegFrames  # (N, 128, 128, 3) uint8 RGB (JpegFrames: decoded when indexed)
    wrist: np.ndarray | JpegFrames  # (N, 128, 128, 3) uint8 RGB
    proprio: np.ndarray  # (N, 8) float32
    actions: np.ndarray  # (N, 7) float32 in [-1, 1]
    episode: np.ndarray  # (N,) int64 index into the per-episode lists
    step: np.ndarray  # (N,) int64 step within its episode
    task_id: list[str]  # per episode
    instruction: list[str]  # per episode
    seed: list[int]  # per episode
    suite: list[str]  # per episode
    # (N, H, 7) float32: per step, the clean expert's actions from that state on, when any loaded
    # file was recorded with a chunk horizon; the other files' rows are their own next H actions
    # (the last repeating past the end), which for an unperturbed file is what the clean expert
    # does there.  None otherwise.
    action_chunks: np.ndarray | None = None

    @property
    def num_episodes(self) -> int:
        return len(self.task_id)

    def __len__(self) -> int:
        return len(self.actions)


def demo_files(path: str | os.PathLike[str]) -> list[Path]:
    """Every finished episode file under `path` (recursively), sorted."""
    root = Path(path)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise DemoFormatError(f"demo path {root} does not exist")
    return sorted(p for p in root.rglob("*.mcap") if not p.name.startswith("."))


def read_episode_metadata(path: str | os.PathLike[str]) -> dict[str, str]:
    from common.mcap_log import read_metadata

    meta = read_metadata(path).get(EPISODE_METADATA)
    if meta is None:
        raise DemoFormatError(f"{path} has no {EPISODE_METADATA!r} metadata: not a demo file")
    if meta.get("format_version") != DEMO_FORMAT_VERSION:
        raise DemoFormatError(f"{path}: demo format {meta.get('format_version')!r}, expected {DEMO_FORMAT_VERSION}")
    return meta


def load_demos(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], *,
               tasks: Iterable[str] | None = None, max_episodes_per_task: int | None = None,
               decode_images: bool = False) -> DemoArrays:
    """Load every demo file under `path` (a file, a suite dir, or a parent of several; or a
    list of such paths, concatenated in order).

    `tasks` keeps only those task ids; `max_episodes_per_task` keeps the first (by file
    name order) so many episodes of each task, from each path of a list.  If any file carries
    per-step chunk labels (`action_chunk`), all must have the same horizon H, and the result has
    `action_chunks` (see DemoArrays).  Images stay JPEG bytes (`JpegFrames`, decoded
    when indexed: 720 episodes ≈ 0.64 GB); the first image of each camera and file is decoded here
    to check its size, and a later undecodable one raises DemoFormatError naming its file and
    step when it is read.  `decode_images` decodes every image now instead, into arrays
    preallocated from the files' step counts (720 episodes: ≈ 7.5 GB), checking them all.
    """
    from common.mcap_log import iter_messages

    wanted = None if tasks is None else set(tasks)
    paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    chosen: list[tuple[Path, dict[str, str], int]] = []
    horizons: dict[int, Path] = {}
    for root in paths:
        counts: dict[str, int] = {}
        for file in demo_files(root):
            meta = read_episode_metadata(file)
            task_id = meta["task_id"]
            if wanted is not None and task_id not in wanted:
                continue
            if max_episodes_per_task is not None and counts.get(task_id, 0) >= max_episodes_per_task:
                continue
            try:
                steps = int(meta["steps"])
                horizon = int(meta.get("chunk_horizon", "0"))
            except ValueError as exc:
                raise DemoFormatError(f"{file}: metadata 'steps' or 'chunk_horizon' is not an integer") from exc
            except KeyError as exc:
                raise DemoFormatError(f"{file}: metadata 'steps' missing") from exc
            if steps <= 0 or horizon < 0:
                raise DemoFormatError(f"{file}: metadata steps={steps} must be > 0 and chunk_horizon={horizon} >= 0")
            if horizon:
                horizons.setdefault(horizon, file)
            counts[task_id] = counts.get(task_id, 0) + 1
            chosen.append((file, meta, steps))
    if not chosen:
        raise DemoFormatError(f"no demo episodes found under {', '.join(map(str, paths))}")
    if len(horizons) > 1:
        raise DemoFormatError("demo files with different chunk horizons: "
                              + ", ".join(f"{h} ({f})" for h, f in sorted(horizons.items())))
    chunk_h = next(iter(horizons), 0)
    total = sum(steps for _, _, steps in chosen)
    size = None  # image size, from the first image read
    av = wr = None
    jpegs = {} if decode_images else {t: JpegFramesBuilder(t, total) for t in (TOPIC_AGENTVIEW, TOPIC_WRIST)}
    pr = np.empty((total, 8), np.float32)
    ac = np.empty((total, 7), np.float32)
    ch = np.empty((total, chunk_h, 7), np.float32) if chunk_h else None
    episode = np.empty(total, np.int64)
    step = np.empty(total, np.int64)
    task_ids: list[str] = []
    instructions: list[str] = []
    seeds: list[int] = []
    suites: list[str] = []
    offset = 0
    for index, (file, meta, steps) in enumerate(chosen):
        seen = {TOPIC_AGENTVIEW: 0, TOPIC_WRIST: 0, TOPIC_PROPRIO: 0, TOPIC_ACTION: 0}
        has_chunks = int(meta.get("chunk_horizon", "0")) > 0
        if has_chunks:
            seen[TOPIC_ACTION_CHUNK] = 0
        for msg in iter_messages(file, topics=seen):
            n = seen[msg.topic]
            if msg.sequence != n:
                raise DemoFormatError(f"{file}: {msg.topic} step {msg.sequence} out of order")
            if n >= steps:
                raise DemoFormatError(f"{file}: more than the {steps} steps its metadata declares on {msg.topic}")
            row = offset + n
            if msg.kind == "image":
                if decode_images or n == 0:
                    try:
                        value = decode_jpeg(msg.value)
                    except WireValueError as exc:
                        raise DemoFormatError(f"{file}: {msg.topic} step {msg.sequence}: {exc}") from exc
                    if size is None:
                        size = value.shape
                        if decode_images:
                            av = np.empty((total, *size), np.uint8)
                            wr = np.empty((total, *size), np.uint8)
                    if value.shape != size:
                        raise DemoFormatError(f"{file}: {msg.topic} step {n} image {value.shape}, expected {size}")
                if decode_images:
                    (av if msg.topic == TOPIC_AGENTVIEW else wr)[row] = value  # type: ignore[index]
                else:
                    jpegs[msg.topic].add(msg.value, str(file), n)
            else:
                target = {TOPIC_PROPRIO: pr, TOPIC_ACTION: ac, TOPIC_ACTION_CHUNK: ch}[msg.topic]
                assert target is not None
                arr = np.asarray(msg.value, np.float32)
                if arr.shape != target.shape[1:]:
                    raise DemoFormatError(f"{file}: {msg.topic} step {n} has shape {arr.shape}, "
                                          f"expected {target.shape[1:]}")
                target[row] = arr
            seen[msg.topic] = n + 1
        if any(v != steps for v in seen.values()):
            raise DemoFormatError(f"{file}: expected {steps} steps per stream, got {seen}")
        if ch is not None and not has_chunks:
            # Its own next actions: for an unperturbed file exactly what the clean expert does from
            # there; for an older perturbed one the recorded continuation (what training used before).
            shifted = chunk_window(np.arange(steps), steps - 1, chunk_h)
            ch[offset:offset + steps] = ac[offset:offset + steps][shifted]
        episode[offset:offset + steps] = index
        step[offset:offset + steps] = np.arange(steps)
        offset += steps
        task_ids.append(meta["task_id"])
        instructions.append(meta["instruction"])
        seeds.append(int(meta["seed"]))
        suites.append(meta["suite"])
    assert size is not None
    if not decode_images:
        av, wr = (jpegs[t].build(size) for t in (TOPIC_AGENTVIEW, TOPIC_WRIST))
    assert av is not None and wr is not None
    return DemoArrays(agentview=av, wrist=wr, proprio=pr, actions=ac, episode=episode, step=step,
                      task_id=task_ids, instruction=instructions, seed=seeds, suite=suites, action_chunks=ch)
