"""The two MimicPlay stages as LeRobot policies.

- `mimicplay_planner/`: stage 1, the goal-conditioned latent planner (human play + robot frames).
- `mimicplay/`: stage 2, the plan-guided GPT controller (robot demos, frozen planner).

Each folder follows LeRobot's layout: `configuration_*.py` (draccus config, registered by name),
`modeling_*.py` (`<Name>Policy`), `processor_*.py` (`make_<type>_pre_post_processors`).
"""
