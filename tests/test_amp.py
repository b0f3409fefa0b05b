"""`use_amp` stays on only where the CPU does bf16 in hardware; elsewhere it would train many times slower."""

from __future__ import annotations

import logging

import pytest

from lerobot_mimicplay.policies.common import amp
from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import MimicPlayConfig
from lerobot_mimicplay.policies.mimicplay_planner.configuration_mimicplay_planner import MimicPlayPlannerConfig


@pytest.mark.parametrize("config_class", [MimicPlayPlannerConfig, MimicPlayConfig])
@pytest.mark.parametrize("native", [True, False])
def test_amp_is_switched_off_on_cpus_that_emulate_bf16(config_class, native, monkeypatch, caplog):
    monkeypatch.setattr(amp, "native_bf16_available", lambda device="cpu": native)
    with caplog.at_level(logging.WARNING, logger=amp.__name__):
        config = config_class(device="cpu", use_amp=True)
    assert config.use_amp is native
    assert ("no native bf16" in caplog.text) is (not native)
    assert config_class(device="cpu", use_amp=False).use_amp is False  # never switched on


def test_non_cpu_devices_are_left_to_lerobot(monkeypatch):
    monkeypatch.setattr(amp, "native_bf16_available", lambda device="cpu": False)

    class Config:
        device = "cuda"
        use_amp = True

    config = Config()
    amp.disable_emulated_cpu_amp(config)
    assert config.use_amp is True
