"""Building blocks shared by both MimicPlay stages.

- `gmm`: the mixture-of-Gaussians head (trajectory in stage 1, action in stage 2) and its likelihood.
- `vision`: the ResNet-18 + spatial-softmax image encoder used for every camera.
- `kl`: the human/robot feature-statistics KL term of stage 1.
- `frames`: episode-aware access to frames the LeRobot loader does not deliver (goal frames,
  future effector positions, frames of a second dataset).
"""
