"""SessionConfig.drop_wait_us: validated, mapped to zenoh's wait_before_drop, on the session CLI."""

from __future__ import annotations

import argparse
import json

import pytest

from common.errors import SessionConfigError
from common.session import MAX_DROP_WAIT_US, SessionConfig, add_session_arguments, session_config_from_args

DROP_KEY = "transport/link/tx/queue/congestion_control/drop/wait_before_drop"


@pytest.mark.parametrize("value", [-1, MAX_DROP_WAIT_US + 1, 1.5, True, "10"])
def test_bad_drop_wait_raises_naming_the_field(value) -> None:
    with pytest.raises(SessionConfigError, match="drop_wait_us"):
        SessionConfig(drop_wait_us=value)


@pytest.mark.parametrize("value", [0, 2_500, MAX_DROP_WAIT_US])
def test_zenoh_accepts_the_drop_wait(value) -> None:
    config = SessionConfig(drop_wait_us=value).to_zenoh()
    assert json.loads(config.get_json(DROP_KEY)) == value


def test_default_drop_wait_reaches_zenoh() -> None:
    assert json.loads(SessionConfig().to_zenoh().get_json(DROP_KEY)) == SessionConfig.drop_wait_us


def test_drop_wait_cli_option() -> None:
    parser = argparse.ArgumentParser()
    add_session_arguments(parser)
    assert session_config_from_args(parser.parse_args([])).drop_wait_us == SessionConfig.drop_wait_us
    assert session_config_from_args(parser.parse_args(["--drop-wait-us", "3000"])).drop_wait_us == 3000
    with pytest.raises(SessionConfigError, match="drop_wait_us"):
        session_config_from_args(parser.parse_args(["--drop-wait-us", "-5"]))
