"""Records name their weights by the tensors' digest and the file's; records made before the
tensors' digest existed match by the file's (evaluation/weights_id.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from evaluation.weights_id import (WeightsId, checkpoint_id, distinct_weights, record_id, weights_file_sha,
                                   weights_sha)
from tests.safetensors_support import resave_header_reversed


def test_record_ids_old_and_new() -> None:
    assert record_id({"weights_sha": "t1", "weights_file_sha": "f1"}) == WeightsId("t1", "f1")
    assert record_id({"weights_sha": "f0"}) == WeightsId(None, "f0")  # before the seventeenth session
    assert record_id({"success": True}) is None and record_id({"weights_sha": None}) is None


@pytest.mark.parametrize("a, b, same", [
    (WeightsId("t1", "f1"), WeightsId("t1", "f2"), True),  # a re-saved file of the same tensors
    (WeightsId("t1", "f1"), WeightsId("t2", "f1"), False),  # cannot happen; the tensors decide
    (WeightsId(None, "f1"), WeightsId("t1", "f1"), True),  # an old record, the file unchanged
    (WeightsId(None, "f1"), WeightsId("t1", "f2"), False),  # an old record, the file re-saved: unknown
    (WeightsId(None, "f1"), WeightsId(None, "f1"), True),
    (WeightsId(None, "f1"), WeightsId(None, "f2"), False),
])
def test_same_as(a: WeightsId, b: WeightsId, same: bool) -> None:
    assert a.same_as(b) is same and b.same_as(a) is same


def test_distinct_weights_links_old_records_through_the_file() -> None:
    old, new, resaved, other = (WeightsId(None, "f1"), WeightsId("t1", "f1"), WeightsId("t1", "f2"),
                                WeightsId("t9", "f9"))
    assert distinct_weights([old, new, resaved, old]) == [old]
    assert distinct_weights([old, resaved]) == [old, resaved]  # nothing links them
    assert distinct_weights([resaved, other, new]) == [resaved, other]
    assert distinct_weights([]) == []


def test_a_resaved_checkpoint_keeps_its_weights_sha(tiny_checkpoints, tmp_path: Path) -> None:
    src = tiny_checkpoints["cloudedge"]
    resave_header_reversed(src, tmp_path / "resaved")
    assert weights_sha(tmp_path / "resaved") == weights_sha(src) and len(weights_sha(src)) == 12
    assert weights_file_sha(tmp_path / "resaved") != weights_file_sha(src)
    assert checkpoint_id(src).same_as(checkpoint_id(tmp_path / "resaved"))
    assert weights_sha(src) != weights_sha(tiny_checkpoints["single_path"])
