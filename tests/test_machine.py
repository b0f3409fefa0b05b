"""The study's machine record: CPU model and bf16 capability named, speed measured or skipped."""

from __future__ import annotations

import os

from lerobot_mimicplay.evaluation import machine
from lerobot_mimicplay.policies.common.bf16_inference import native_bf16_available


def test_the_cpu_model_is_read_from_cpuinfo_and_falls_back_without_one(monkeypatch):
    cpuinfo = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC   7B13 64-Core Processor\n"
    assert machine.cpu_model(cpuinfo) == "AMD EPYC 7B13 64-Core Processor"
    monkeypatch.setattr(machine.platform, "processor", lambda: "")
    assert machine.cpu_model("processor\t: 0\nmodel name\t:\n") == "unknown cpu"


def test_the_description_names_cores_and_whether_bf16_is_native():
    description = machine.machine_description()
    assert f"{os.cpu_count()} cores" in description
    assert ("no native bf16" in description) is (not native_bf16_available("cpu"))


def test_a_zero_second_probe_measures_nothing():
    assert machine.resnet18_images_per_s(0) is None
