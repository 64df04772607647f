"""The delay sampler: k ~ Uniform{1..d_max}, d_max = 0 synchronous, source frame clamped at 0."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.delay import DelaySampler, env_seed, episode_rng, parse_d_max
from evaluation.errors import EvalConfigError


@pytest.mark.parametrize("d_max", [1, 5, 40])
def test_k_is_uniform_on_1_to_d_max(d_max: int) -> None:
    s = DelaySampler(d_max, np.random.default_rng(0))
    n = 2000 * d_max
    ks = np.array([s.sample() for _ in range(n)])
    assert ks.min() == 1 and ks.max() == d_max
    counts = np.bincount(ks, minlength=d_max + 1)[1:]
    # chi-square against uniform; the 0.999 quantile for 39 dof is ~72.1 (≈ 10.8 for 1 dof)
    chi2 = float(((counts - n / d_max) ** 2 / (n / d_max)).sum())
    assert chi2 < {1: 10.9, 5: 18.5, 40: 72.1}[d_max], chi2
    assert abs(ks.mean() - (d_max + 1) / 2) < 0.05 * d_max + 0.02


def test_d_max_zero_is_synchronous_and_start_is_clamped() -> None:
    s = DelaySampler(0, np.random.default_rng(1))
    assert all(s.source_frame(t) == (0, t) for t in range(20))
    s = DelaySampler(10, np.random.default_rng(2))
    for t in range(30):
        k, src = s.source_frame(t)
        assert 1 <= k <= 10 and src == max(t - k, 0)


def test_streams_are_reproducible_and_distinct() -> None:
    a = [episode_rng(0, "spatial/x", 10, 3).integers(0, 1000) for _ in range(2)]
    assert a[0] == a[1]
    assert episode_rng(0, "spatial/x", 10, 3).integers(0, 10**9) != episode_rng(0, "spatial/x", 10, 4).integers(0, 10**9)
    assert env_seed(0, 5) != env_seed(1, 5) and env_seed(0, 5) >= 1_000_000


def test_bad_d_max_names_the_field() -> None:
    with pytest.raises(EvalConfigError, match="d-max"):
        parse_d_max("0,ten")
    with pytest.raises(EvalConfigError, match="^--d-max '0,-5': expected a non-empty list"):
        parse_d_max("0,-5")
    with pytest.raises(EvalConfigError, match="^--delays ',': expected a non-empty list"):
        parse_d_max(",", "--delays")  # the option the text came from (eval diagnose, eval reliance)
    with pytest.raises(EvalConfigError, match="d_max"):
        DelaySampler(-1, np.random.default_rng(0))
