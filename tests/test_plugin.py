"""The plugin is found by LeRobot's own discovery, with no flags, and stays light to import."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from lerobot_mimicplay.plugin import ENV_TYPES, POLICY_TYPES


def run_python(code: str) -> str:
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_lerobot_plugin_discovery_registers_all_names():
    # A fresh interpreter: nothing of ours imported until LeRobot's discovery imports it.
    out = run_python(
        "import json, sys\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "before = 'lerobot_mimicplay' in sys.modules\n"
        "register_third_party_plugins()\n"
        "print(json.dumps({'before': before, 'policies': list(PreTrainedConfig.get_known_choices()),"
        " 'envs': list(EnvConfig.get_known_choices())}))\n"
    )
    found = json.loads(out.strip().splitlines()[-1])
    assert found["before"] is False
    for name in POLICY_TYPES:
        assert name in found["policies"]
    for name in ENV_TYPES:
        assert name in found["envs"]


@pytest.mark.parametrize(
    ("script", "args", "expected_flag"),
    [
        ("lerobot-train", ["--policy.type=mimicplay"], "--policy.planner_path"),
        ("lerobot-train", ["--policy.type=mimicplay_planner"], "--policy.kl_weight"),
        ("lerobot-eval", ["--env.type=mimicplay_kitchen"], "--env.episode_length"),
    ],
)
def test_lerobot_console_scripts_know_our_types(console_script, script, args, expected_flag):
    """LeRobot's CLIs parse our types and list their fields: discovery works without any flag."""
    result = subprocess.run(
        [console_script(script), *args, "--help"], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert expected_flag in result.stdout


def test_import_is_light():
    """`import lerobot_mimicplay` pulls in neither torch, mujoco nor lerobot (timing: benchmarks/bench_import.py)."""
    out = run_python(
        "import sys, json\n"
        "import lerobot_mimicplay\n"
        "print(json.dumps(sorted(m for m in ('torch', 'mujoco', 'lerobot', 'gymnasium', 'cv2') if m in sys.modules)))\n"
    )
    assert json.loads(out.strip()) == []


def test_lazy_public_names_resolve():
    import lerobot_mimicplay

    assert lerobot_mimicplay.MimicPlayConfig.__name__ == "MimicPlayConfig"
    assert lerobot_mimicplay.MimicPlayPlannerConfig.__name__ == "MimicPlayPlannerConfig"
    assert lerobot_mimicplay.MimicPlayKitchenEnvConfig.__name__ == "MimicPlayKitchenEnvConfig"
    with pytest.raises(AttributeError, match="no attribute"):
        lerobot_mimicplay.DoesNotExist  # noqa: B018


def test_register_defaults_to_offline_but_respects_user_choice():
    out = run_python(
        "import os\n"
        "os.environ.pop('HF_HUB_OFFLINE', None)\n"
        "import huggingface_hub.constants as c\n"
        "from lerobot_mimicplay.plugin import register\n"
        "register()\n"
        "print(os.environ['HF_HUB_OFFLINE'], c.HF_HUB_OFFLINE)\n"
    )
    assert out.split() == ["1", "True"]
    out = run_python(
        "import os\n"
        "os.environ['HF_HUB_OFFLINE'] = '0'\n"
        "import huggingface_hub.constants as c\n"
        "from lerobot_mimicplay.plugin import register\n"
        "register()\n"
        "print(os.environ['HF_HUB_OFFLINE'], c.HF_HUB_OFFLINE)\n"
    )
    assert out.split() == ["0", "False"]
