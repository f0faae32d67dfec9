"""How long a node that refuses its configuration waits for a /diagnostics reader."""

from __future__ import annotations

import pytest

from formation_control.ros import health
from formation_control.ros.names import CONFIG_ERROR_LINGER_ENV


def test_the_default_is_three_seconds(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(CONFIG_ERROR_LINGER_ENV, raising=False)
    assert health.config_error_linger() == health.CONFIG_ERROR_LINGER_S == 3.0


@pytest.mark.parametrize('text, expected', [('0', 0.0), ('30', 30.0), ('12.5', 12.5),
                                            ('300', 300.0)])
def test_the_environment_sets_it(monkeypatch: pytest.MonkeyPatch, text: str,
                                 expected: float) -> None:
    monkeypatch.setenv(CONFIG_ERROR_LINGER_ENV, text)
    assert health.config_error_linger() == expected


@pytest.mark.parametrize('text', ['', 'soon', '-1', '301', 'nan', 'inf', '1e400', 'x' * 10_000])
def test_a_bad_value_falls_back_to_the_default(monkeypatch: pytest.MonkeyPatch,
                                               text: str) -> None:
    # the error being reported comes first: a bad linger only costs the default wait
    monkeypatch.setenv(CONFIG_ERROR_LINGER_ENV, text)
    assert health.config_error_linger() == health.CONFIG_ERROR_LINGER_S
