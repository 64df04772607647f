"""Bounded-number argparse types: valid ranges accepted, everything else rejected with the range."""

from __future__ import annotations

import argparse

import pytest

from common.cli_types import bounded, positive


@pytest.mark.parametrize("parse, good, bad, message", [
    (positive(int), ["1", "40"], ["0", "-3", "1.5", "x"], "an integer > 0"),
    (positive(float), ["0.001", "5"], ["0", "-1", "nan", "inf", "x"], "a number > 0"),
    (bounded(int, 0), ["0", "7"], ["-1"], "an integer >= 0"),
    (bounded(float, 0, 1), ["0", "1", "0.5"], ["-0.1", "1.01"], "a number in [0, 1]"),
    (bounded(float, 0, 1, hi_open=True), ["0", "0.99"], ["1", "1.0"], "a number in [0, 1)"),
    (bounded(int, 0, 99, note="(0 = off)"), ["0", "99"], ["100", "-1"], "an integer in [0, 99] (0 = off)"),
])
def test_bounded_accepts_the_range_and_names_it_on_rejection(parse, good, bad, message) -> None:
    for text in good:
        assert parse(text) == type(parse(text))(text)
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError) as err:
            parse(text)
        assert message in str(err.value) and repr(text) in str(err.value)


def test_argparse_reports_the_option_and_the_range(capsys) -> None:
    p = argparse.ArgumentParser(prog="x")
    p.add_argument("--workers", type=positive(int))
    with pytest.raises(SystemExit):
        p.parse_args(["--workers", "0"])
    assert "argument --workers: must be an integer > 0, got '0'" in capsys.readouterr().err
