"""Speed of the sim kitchen env on this machine (CPU rendering with llvmpipe).

    python benchmarks/bench_env.py                 # 84x84, 300 steps of scripted-expert actions
    python benchmarks/bench_env.py --steps 500 --image-size 84 128

Prints, per image size: one full env step (control + 25 physics substeps + three camera renders),
a physics-only step (no rendering), and the three renders alone; median and 90th percentile, in ms,
against the targets (full step <= 50 ms, physics step <= 5 ms).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

TARGET_FULL_MS = 50.0
TARGET_PHYSICS_MS = 5.0


def _expert_actions(task: str, steps: int, seed: int) -> list[np.ndarray]:
    """Realistic actions (arm moving, gripper opening and closing), recorded once without rendering."""
    from lerobot_mimicplay.datagen.expert import ScriptedExpert
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    env = MimicPlayKitchenEnv(task, obs_type="agent_pos", episode_length=steps + 1)
    env.reset(seed=seed)
    expert = ScriptedExpert(env, seed=seed)
    actions = []
    for _ in range(steps):
        action = expert.act()
        actions.append(action)
        env.step(action)
    env.close()
    return actions


def _time_steps(env, actions: list[np.ndarray], seed: int) -> np.ndarray:
    env.reset(seed=seed)
    times = []
    for action in actions:
        start = time.perf_counter()
        env.step(action)
        times.append(time.perf_counter() - start)
    return np.array(times) * 1000.0


def _time_renders(env, repeats: int) -> np.ndarray:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        env._render_cameras()
        times.append(time.perf_counter() - start)
    return np.array(times) * 1000.0


def _time_asset_meshes(size: int, repeats: int) -> np.ndarray:
    """The same three renders with the asset's full robot meshes (~134k more triangles), for comparison."""
    import mujoco

    from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST
    from lerobot_mimicplay.envs.kitchen_env import HOME_ARM_QPOS
    from lerobot_mimicplay.envs.scene import ARM_JOINTS, build_kitchen_spec

    model = build_kitchen_spec(low_poly_robot=False).compile()
    data = mujoco.MjData(model)
    for joint, q in zip(ARM_JOINTS, HOME_ARM_QPOS, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(joint).id]] = q
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, size, size)
    times = []
    try:
        for _ in range(repeats):
            start = time.perf_counter()
            for camera in (CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST):
                renderer.update_scene(data, camera=camera)
                renderer.render()
            times.append(time.perf_counter() - start)
    finally:
        renderer.close()
    return np.array(times) * 1000.0, model.nmeshface


def _row(name: str, ms: np.ndarray, target: float | None) -> str:
    verdict = "" if target is None else ("  meets target" if np.median(ms) <= target else f"  MISSES target {target:.0f} ms")
    return f"  {name:34s} median {np.median(ms):6.1f} ms   p90 {np.percentile(ms, 90):6.1f} ms{verdict}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--image-size", type=int, nargs="+", default=[84])
    parser.add_argument("--task", default="task_1")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from lerobot_mimicplay.envs.kitchen_env import SUBSTEPS, MimicPlayKitchenEnv
    from lerobot_mimicplay.rendering import configure_headless_gl

    backend = configure_headless_gl()
    actions = _expert_actions(args.task, args.steps, args.seed)
    physics_env = MimicPlayKitchenEnv(args.task, obs_type="agent_pos", episode_length=args.steps + 1)
    model = physics_env.model
    print(f"Kitchen env speed: {args.steps} steps of '{args.task}' expert actions, GL backend {backend}")
    print(f"  scene: {model.nmeshface} mesh triangles, {model.ngeom} geoms, {SUBSTEPS} substeps of "
          f"{model.opt.timestep * 1000:.0f} ms per 20 Hz control step")
    physics_env.step(actions[0])  # warm-up
    physics = _time_steps(physics_env, actions, args.seed)
    physics_env.close()
    print(_row("physics-only step (control + IK)", physics, TARGET_PHYSICS_MS))
    for size in args.image_size:
        env = MimicPlayKitchenEnv(args.task, observation_height=size, observation_width=size, episode_length=args.steps + 1)
        env.reset(seed=args.seed)
        full = _time_steps(env, actions, args.seed)
        renders = _time_renders(env, min(100, args.steps))
        env.close()
        print(f" {size}x{size} images:")
        print(_row("full step incl. 3 renders", full, TARGET_FULL_MS))
        print(_row("3 renders alone", renders, None))
        asset, faces = _time_asset_meshes(size, min(50, args.steps))
        print(_row(f"3 renders, asset robot ({faces} tri)", asset, None))
        print(f"  {'control rate with rendering':34s} {1000.0 / np.median(full):6.1f} Hz (paper's real robot: 17 Hz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
