"""`JpegFrames`: a demo set's camera images kept as their JPEG bytes, decoded when indexed.

A decoded 128² RGB frame is 48 KB; its JPEG (quality 90) is ≈ 4.3 KB.  Training reads images only
to build or check the frozen-feature cache, so `sim.demos.load_demos` keeps the bytes and lets the
cache decode what it needs: the 720 demo episodes' two cameras then cost 0.64 GB instead of
7.5 GB, and a cache hit decodes only the frames its episode keys sample.

Indexing follows numpy for the first axis (an int, a slice, an int array or a bool mask) and
returns a fresh uint8 array; `np.asarray(frames)` decodes everything.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from common.errors import WireValueError
from common.jpeg import decode_jpeg
from sim.errors import DemoFormatError


class JpegFrames:
    """N RGB uint8 images of one shape, stored as concatenated JPEG bytes.

    `blob[offsets[i]:offsets[i+1]]` is image i; `sources[row_source[i]]` names where it came from
    (a demo file), `steps[i]` its step there, so a bad image raises DemoFormatError naming both."""

    def __init__(self, blob: np.ndarray, offsets: np.ndarray, image_shape: tuple[int, int, int],
                 topic: str, sources: Sequence[str], row_source: np.ndarray, steps: np.ndarray) -> None:
        n = len(offsets) - 1
        if n < 0 or len(row_source) != n or len(steps) != n:
            raise ValueError(f"offsets ({len(offsets)}), row_source ({len(row_source)}) and steps ({len(steps)}) "
                             "disagree on the image count")
        if len(image_shape) != 3 or image_shape[2] != 3:
            raise ValueError(f"image_shape {image_shape} must be (H, W, 3)")
        self._blob = blob
        self._offsets = offsets
        self._hw = (int(image_shape[0]), int(image_shape[1]))
        self._topic = topic
        self._sources = list(sources)
        self._row_source = row_source
        self._steps = steps

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (len(self), *self._hw, 3)

    @property
    def dtype(self) -> np.dtype[Any]:
        return np.dtype(np.uint8)

    @property
    def ndim(self) -> int:
        return 4

    @property
    def nbytes(self) -> int:
        """Bytes held (the compressed images and their offsets), not the decoded size."""
        return int(self._blob.nbytes + self._offsets.nbytes + self._row_source.nbytes + self._steps.nbytes)

    def __len__(self) -> int:
        return len(self._offsets) - 1

    def jpeg(self, i: int) -> bytes:
        """The stored JPEG bytes of image i."""
        return self._blob[self._offsets[i]:self._offsets[i + 1]].tobytes()

    def _decode(self, i: int, out: np.ndarray) -> None:
        try:
            out[...] = decode_jpeg(self.jpeg(i), expect_hw=self._hw)
        except WireValueError as exc:
            raise DemoFormatError(f"{self._sources[self._row_source[i]]}: {self._topic} step {self._steps[i]}: "
                                  f"{exc}") from exc

    def _rows(self, key: Any) -> np.ndarray:
        if isinstance(key, slice):
            return np.arange(*key.indices(len(self)))
        idx = np.asarray(key)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise IndexError(f"boolean index of shape {idx.shape} for {len(self)} images")
            return np.flatnonzero(idx)
        if idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise IndexError(f"JpegFrames index must be an int, a slice or a 1-d int/bool array, got {key!r:.80}")
        n = len(self)
        if idx.size and (idx.max() >= n or idx.min() < -n):
            raise IndexError(f"index out of range for {n} images")
        return np.where(idx < 0, idx + n, idx)

    def __getitem__(self, key: Any) -> np.ndarray:
        if isinstance(key, (int, np.integer)):
            i = int(key)
            if not -len(self) <= i < len(self):
                raise IndexError(f"image {i} out of range for {len(self)} images")
            out = np.empty((*self._hw, 3), np.uint8)
            self._decode(i % len(self), out)
            return out
        rows = self._rows(key)
        out = np.empty((len(rows), *self._hw, 3), np.uint8)
        for j, i in enumerate(rows):
            self._decode(int(i), out[j])
        return out

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        arr = self[:]
        return arr if dtype is None else arr.astype(dtype)

    def __repr__(self) -> str:
        return f"JpegFrames({self._topic}, {len(self)} × {self._hw[0]}×{self._hw[1]}, {self.nbytes / 1e6:.1f} MB)"


class JpegFramesBuilder:
    """Appends images in row order, then `build()`s the JpegFrames (one bytearray, no copy)."""

    def __init__(self, topic: str, total: int) -> None:
        self._topic = topic
        self._data = bytearray()
        self._offsets = np.zeros(total + 1, np.int64)
        self._row_source = np.zeros(total, np.int32)
        self._steps = np.zeros(total, np.int32)
        self._sources: list[str] = []
        self._n = 0

    def add(self, jpeg: bytes, source: str, step: int) -> None:
        if self._n >= len(self._steps):
            raise ValueError(f"more than the {len(self._steps)} images declared")
        if not self._sources or self._sources[-1] != source:
            self._sources.append(source)
        self._data += jpeg
        self._row_source[self._n] = len(self._sources) - 1
        self._steps[self._n] = step
        self._n += 1
        self._offsets[self._n] = len(self._data)

    def build(self, image_shape: tuple[int, int, int]) -> JpegFrames:
        if self._n != len(self._steps):
            raise ValueError(f"{self._n} images added, {len(self._steps)} declared")
        return JpegFrames(np.frombuffer(self._data, np.uint8), self._offsets, image_shape, self._topic,
                          self._sources, self._row_source, self._steps)
