"""The stage runtime's parts that need no bus: options, channel table."""

from __future__ import annotations

import pytest

import cgfm
from cgfm import stage


def test_options_come_from_the_launchers_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CGFM_DOMAIN", "t-1")
    monkeypatch.setenv("CGFM_STAGE", "relay")
    monkeypatch.setenv("CGFM_RATE_HZ", "50")
    monkeypatch.delenv("CGFM_HEARTBEAT_MS", raising=False)
    monkeypatch.delenv("CGFM_HEAP_RESERVE_MIB", raising=False)
    options = cgfm.Options.from_env("x", 10.0)
    assert (options.domain, options.name, options.rate_hz, options.heartbeat_interval_s) == (
        "t-1",
        "relay",
        50.0,
        0.1,
    )


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("CGFM_RATE_HZ", "fast"),
        ("CGFM_RATE_HZ", "0"),
        ("CGFM_STAGE", "a/b"),
        ("CGFM_HEARTBEAT_MS", "0"),
        ("CGFM_HEAP_RESERVE_MIB", "48"),
    ],
)
def test_bad_options_name_the_variable(monkeypatch: pytest.MonkeyPatch, key: str, value: str) -> None:
    monkeypatch.setenv(key, value)
    with pytest.raises(cgfm.StageError, match=key):
        cgfm.Options.from_env("x", 10.0)


def test_channels_match_the_rust_delivery_modes() -> None:
    assert stage.channel_info("perception/detections") == (True, 64, 200)
    assert stage.channel_info("status/heartbeat")[0] is False
    with pytest.raises(cgfm.StageError, match="unknown channel `no/such`"):
        stage.channel_info("no/such")


def test_a_heartbeat_as_the_runtime_builds_it_encodes() -> None:
    beat = {
        "stage": "relay",
        "pid": 1,
        "seq": 1,
        "uptime_ms": 5,
        "counters": {
            "ticks": 1,
            "messages_in": 2,
            "messages_out": 2,
            "undelivered": 0,
            "rejected_inputs": 0,
            "requests_served": 0,
        },
        "rate_hz": 0.0,
        "last_latency_ms": None,
        "last_frame_age_ms": None,
        "channels": [
            {"channel": "perception/detections", "direction": "out", "lossless": True, "messages": 2, "rate_hz": 0.0}
        ],
        "gauges": [("relayed", 2.0)],
    }
    name, back = cgfm.decode(cgfm.encode("Heartbeat", beat))
    assert name == "Heartbeat" and back["channels"][0]["direction"] == "out"
    assert back["gauges"] == [("relayed", 2.0)]
