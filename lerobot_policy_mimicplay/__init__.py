"""The module LeRobot imports to find this plugin.

`lerobot.utils.import_utils.register_third_party_plugins()` imports every installed
distribution whose name starts with `lerobot_policy_` as a module of that same name. This shim is
that module: importing it registers both MimicPlay policies and the `mimicplay_kitchen` env with
LeRobot's draccus registries. The code itself lives in `lerobot_mimicplay`.
"""

from lerobot_mimicplay.plugin import register

register()
