"""The weight average: the bias-corrected EMA it should be, swapped in and out, and its resumable state."""

from __future__ import annotations

import pytest
import torch

from policy.weight_average import WeightAverage


def test_average_is_the_bias_corrected_exponential_mean_of_the_visited_weights() -> None:
    p = torch.nn.Parameter(torch.tensor([0.0, 10.0]))
    avg = WeightAverage([p], decay=0.9)
    assert torch.equal(avg.averages()[0], p.detach())  # before any update: the weights themselves
    visited = [torch.tensor([1.0, 2.0]), torch.tensor([3.0, -4.0]), torch.tensor([5.0, 6.0])]
    for v in visited:
        with torch.no_grad():
            p.copy_(v)
        avg.update()
    n = len(visited)
    w = [(1 - 0.9) * 0.9 ** (n - 1 - k) for k in range(n)]  # the initial [0, 10] gets no weight
    expected = sum(wk * v for wk, v in zip(w, visited)) / sum(w)
    torch.testing.assert_close(avg.averages()[0], expected)
    # one update: exactly the weights after it (no pull towards the zero start)
    q = torch.nn.Parameter(torch.tensor([7.0]))
    one = WeightAverage([q], decay=0.999)
    one.update()
    torch.testing.assert_close(one.averages()[0], torch.tensor([7.0]))


def test_swapped_in_holds_the_average_and_gives_the_weights_back_even_on_error() -> None:
    p = torch.nn.Parameter(torch.tensor([1.0]))
    avg = WeightAverage([p], decay=0.5)
    avg.update()
    with torch.no_grad():
        p.copy_(torch.tensor([3.0]))
    avg.update()  # (0.25·1 + 0.5·3) / 0.75 = 7/3
    with avg.swapped_in():
        torch.testing.assert_close(p.detach(), torch.tensor([7.0 / 3.0]))
    assert p.item() == 3.0
    with pytest.raises(RuntimeError, match="boom"):
        with avg.swapped_in():
            raise RuntimeError("boom")
    assert p.item() == 3.0


def test_state_round_trip_and_bad_state() -> None:
    p = torch.nn.Parameter(torch.arange(4.0))
    avg = WeightAverage([p], decay=0.8)
    avg.update()
    avg.update()
    state = avg.state_tensors("ema.")
    other = WeightAverage([torch.nn.Parameter(torch.zeros(4))], decay=0.8)
    other.load_state_tensors(state, "ema.")
    assert other.updates == 2
    torch.testing.assert_close(other.averages()[0], avg.averages()[0])
    with pytest.raises(ValueError, match="shape"):
        WeightAverage([torch.nn.Parameter(torch.zeros(3))], 0.8).load_state_tensors(state, "ema.")
    with pytest.raises(KeyError):
        other.load_state_tensors({}, "ema.")
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="decay"):
            WeightAverage([p], bad)
