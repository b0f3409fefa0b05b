"""`mimicplay_ee_bridge`: a joint-space robot (the sim Franka's joints as a driver reports them, see
fake_joint_robot.py) behind the end-effector interface the policies act through."""

from __future__ import annotations

import numpy as np
import pytest
from fake_joint_robot import GRIPPER, JOINTS, export_franka_model, franka_layout, home_degrees, write_layout
from scipy.spatial.transform import Rotation

# The robot's base frame: 90 degrees about z from the calibration's world, 0.3 m away.
CM_STEPS = {"source": "from_states", "max_translation_m": 0.01, "max_rotation_rad": 0.1}  # action scales per step
WORLD_FROM_BASE = [[0.0, -1.0, 0.0, -0.25], [1.0, 0.0, 0.0, -0.1], [0.0, 0.0, 1.0, 0.3], [0, 0, 0, 1.0]]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return export_franka_model(tmp_path_factory.mktemp("model"))


def _bridge(tmp_path, model, layout_changes=None, inner=None, **config):
    from lerobot_mimicplay.record.config_ee_bridge import MimicPlayEEBridgeConfig
    from lerobot_mimicplay.record.ee_bridge import MimicPlayEEBridge

    layout = write_layout(tmp_path, franka_layout(model, **(layout_changes or {})))
    bridge = MimicPlayEEBridge(MimicPlayEEBridgeConfig(id="arm", calibration_dir=tmp_path / "calib", layout=str(layout),
                                                       inner=inner or {"type": "fake_joint_franka"}, **config))
    assert bridge.inner.calibration_dir == tmp_path / "calib"  # passed on: nothing is written to the home folder
    bridge.connect()
    return bridge


def _tcp(bridge) -> tuple[np.ndarray, Rotation]:
    obs = bridge.get_observation()
    quat = [obs[f"tcp_{c}.pos"] for c in ("qw", "qx", "qy", "qz")]
    return np.array([obs[f"tcp_{c}.pos"] for c in "xyz"]), Rotation.from_quat(quat, scalar_first=True)


def _lerobot_return(robot, initial: dict, duration_s: float) -> None:
    """LeRobot's own return to the start pose (lerobot-rollout's), at 50 actions per second."""
    from types import SimpleNamespace

    from lerobot.rollout.strategies.core import RolloutStrategy

    RolloutStrategy._return_to_initial_position(SimpleNamespace(robot_wrapper=robot, initial_position=initial),
                                                duration_s=duration_s, fps=50)


def _action(**values) -> dict:
    from lerobot_mimicplay.record.ee_bridge import BRIDGE_ACTION_NAMES

    return {name: float(values.get(name.split(".")[0], 1.0 if name == "gripper.vel" else 0.0)) for name in BRIDGE_ACTION_NAMES}


def test_bridge_observes_the_tcp_by_forward_kinematics_in_the_policys_order(tmp_path, model):
    from lerobot_mimicplay.envs.scene import ARM_JOINTS, TCP_SITE, build_kitchen_spec
    from lerobot_mimicplay.record.ee_bridge import OBSERVATION_NAMES

    import mujoco  # after the env module, which picks the headless GL backend first

    bridge = _bridge(tmp_path, model, {"world_from_robot": WORLD_FROM_BASE})
    obs = bridge.get_observation()
    scalars = [k for k, v in bridge.observation_features.items() if v is float]
    # [state 8, effector 3]: the order the policy's pre-processor splits by default.
    assert scalars == list(OBSERVATION_NAMES) == [
        "tcp_x.pos", "tcp_y.pos", "tcp_z.pos", "tcp_qw.pos", "tcp_qx.pos", "tcp_qy.pos", "tcp_qz.pos",
        "gripper_opening.pos", "effector_x.pos", "effector_y.pos", "effector_z.pos"]
    assert {k for k, v in bridge.observation_features.items() if v is not float} == {"left", "right", "wrist"}
    assert [int(obs[c][0, 0, 0]) for c in ("left", "right", "wrist")] == [0, 40, 80]  # front, side, hand
    # The sim's own model at the home posture, moved into the calibration's world frame.
    sim = build_kitchen_spec().compile()
    data = mujoco.MjData(sim)
    for joint, value in zip(ARM_JOINTS, np.radians(home_degrees()), strict=True):
        data.qpos[sim.jnt_qposadr[sim.joint(joint).id]] = value
    mujoco.mj_kinematics(sim, data)
    transform = np.array(WORLD_FROM_BASE)
    expected = transform[:3, :3] @ data.site_xpos[sim.site(TCP_SITE).id] + transform[:3, 3]
    position, rotation = _tcp(bridge)
    np.testing.assert_allclose(position, expected, atol=1e-6)
    expected_rotation = Rotation.from_matrix(transform[:3, :3] @ data.site_xmat[sim.site(TCP_SITE).id].reshape(3, 3))
    assert (rotation * expected_rotation.inv()).magnitude() < 1e-5
    assert obs["gripper_opening.pos"] == pytest.approx(0.08)
    np.testing.assert_allclose([obs[f"effector_{c}.pos"] for c in "xyz"], position, atol=1e-9)


def test_actions_move_the_tcp_in_the_world_frame_by_the_layouts_scales(tmp_path, model):
    scales = {"source": "from_states", "max_translation_m": 0.015, "max_rotation_rad": 0.05,
              "gripper": {"name": GRIPPER, "closed": 10.0, "open": 90.0}}
    bridge = _bridge(tmp_path, model, {"world_from_robot": WORLD_FROM_BASE, "action": scales})
    start, start_rotation = _tcp(bridge)
    for _ in range(7):
        bridge.send_action(_action(dx=1.0))
    position, rotation = _tcp(bridge)
    np.testing.assert_allclose(position - start, [0.105, 0.0, 0.0], atol=1e-3)  # 7 x 0.015 m along world x
    assert (rotation * start_rotation.inv()).magnitude() < 0.01
    for _ in range(3):
        bridge.send_action(_action(drz=1.0))
    turned_position, turned = _tcp(bridge)
    turn = (turned * rotation.inv()).as_rotvec()  # world frame
    np.testing.assert_allclose(turn, [0.0, 0.0, 0.15], atol=2e-3)  # 3 x 0.05 rad about world z
    assert np.linalg.norm(turned_position - position) < 1e-3
    # Joint 6 ended at its limit on the way: locked there, the other six still met the pose (without
    # the lock the turn was 0.02 rad off axis).
    assert bridge.inner.joints[5] == pytest.approx(np.degrees(bridge.kinematics._high[5]), abs=1e-6)
    # The gripper command goes onto action.gripper's range (it takes precedence over `gripper`).
    for command, expected in ((-1.0, 10.0), (0.0, 50.0), (1.0, 90.0)):
        bridge.send_action(_action(gripper=command))
        assert bridge.inner.gripper == pytest.approx(expected)


def test_frames_are_resized_to_the_training_size_and_unmapped_actuators_are_held(tmp_path, model):
    bridge = _bridge(tmp_path, model, image_size=[16, 24], inner={"type": "fake_joint_franka", "extra_actuator": True})
    assert bridge.observation_features["left"] == (16, 24, 3)
    assert bridge.get_observation()["wrist"].shape == (16, 24, 3)
    bridge.send_action(_action(dz=1.0))
    assert bridge.inner.sent[-1]["led.pos"] == pytest.approx(0.7)  # held at its measured value


def test_a_lagging_servo_still_moves_at_the_commanded_speed(tmp_path, model):
    """The target leads the measured pose (as in the sim), so an arm that covers half the way to its
    joint target per step still travels the commanded 1 cm per step once it is moving; commanding
    measured pose + delta instead would halve the speed."""
    scales = CM_STEPS
    bridge = _bridge(tmp_path, model, {"action": scales}, inner={"type": "fake_joint_franka", "servo_fraction": 0.5})
    start, _ = _tcp(bridge)
    path = [start]
    for _ in range(10):
        bridge.send_action(_action(dx=1.0))
        path.append(_tcp(bridge)[0])
    steps = np.diff(np.array(path)[:, 0])
    assert steps[0] == pytest.approx(0.005, abs=1e-3)  # the first step: half the way
    assert np.all(steps[-5:] == pytest.approx(0.01, abs=1e-3))  # then the commanded speed
    assert path[-1][0] - start[0] == pytest.approx(0.09, abs=5e-3)  # about one step behind the target


def test_a_redundant_arm_keeps_its_posture_over_repeated_tcp_circles(tmp_path, model):
    """Least squares is not cyclic: without the pull towards the rest posture the seven joints drift
    with every circle (a joint 25 degrees off after three, measured; 0.5 with the pull), while the
    TCP follows the circle either way (0.03 mm)."""
    scales = CM_STEPS
    drift, tracking = {}, {}
    for gain in (0.0, 0.1):
        folder = tmp_path / f"gain{gain}"
        folder.mkdir()
        bridge = _bridge(folder, model, {"action": scales}, rest_gain=gain)
        start_joints = bridge.inner.joints.copy()
        start, _ = _tcp(bridge)
        errors = []
        for _ in range(3):
            for k in range(60):  # a 3-cm circle in the horizontal plane, 60 steps of ~3 mm
                a0, a1 = 2 * np.pi * k / 60, 2 * np.pi * (k + 1) / 60
                delta = 0.03 * np.array([np.sin(a1) - np.sin(a0), np.cos(a0) - np.cos(a1), 0.0])
                bridge.send_action(_action(dx=delta[0] / 0.01, dy=delta[1] / 0.01))
                errors.append(np.linalg.norm(_tcp(bridge)[0] - start - 0.03 * np.array([np.sin(a1), 1 - np.cos(a1), 0.0])))
        drift[gain] = np.abs(bridge.inner.joints - start_joints).max()
        tracking[gain] = max(errors)
    assert drift[0.0] > 15.0  # degrees: the drift is real
    assert drift[0.1] < 3.0
    assert tracking[0.1] < 2e-3 and tracking[0.0] < 2e-3  # the TCP's path is the same (metres)
    with pytest.raises(Exception, match="rest_joints has 3 values"):
        _bridge(tmp_path, model, rest_joints=[0.0, 0.0, 0.0])


def test_a_blocked_arm_does_not_wind_the_target_up(tmp_path, model):
    """Pushing against an obstacle: the joints do not follow, and the target stays within max_lead_m
    and max_lead_rad of the measured pose."""
    from lerobot_mimicplay.record.kinematics import MujocoKinematics

    bridge = _bridge(tmp_path, model, max_joint_step_rad=1.0)  # the lead alone bounds the commands here
    start, _ = _tcp(bridge)
    inner = bridge.inner
    inner.send_action = lambda action: inner.sent.append(dict(action)) or action  # the arm does not move
    for _ in range(20):
        bridge.send_action(_action(dx=1.0))
    fk = MujocoKinematics(model, [f"robot:panda0_joint{i}" for i in range(1, 8)], "end_effector", units="deg")
    commanded, _ = fk.poses(np.array([[action[n] for n in JOINTS] for action in inner.sent[-1:]]))
    lead = commanded[0] - start
    assert lead[0] == pytest.approx(bridge.config.max_lead_m, abs=2e-3) and abs(lead[1]) < 2e-3  # not 20 x 0.02 m
    _, start_rotation = _tcp(bridge)
    for _ in range(10):
        bridge.send_action(_action(drz=1.0))
    _, commanded_rotation = fk.poses(np.array([[inner.sent[-1][n] for n in JOINTS]]))
    angle = (Rotation.from_matrix(commanded_rotation[0]) * start_rotation.inv()).magnitude()
    assert angle == pytest.approx(bridge.config.max_lead_rad, abs=0.02)  # not 10 x 0.1 rad


def test_bad_setups_and_actions_are_refused_before_the_robot_moves(tmp_path, model):
    from lerobot_mimicplay.record.config_ee_bridge import MimicPlayEEBridgeConfig
    from lerobot_mimicplay.record.ee_bridge import BridgeError, MimicPlayEEBridge

    cartesian = {"tcp": {"position": ["x.pos", "y.pos", "z.pos"], "orientation": ["qw", "qx", "qy", "qz"]}}
    with pytest.raises(BridgeError, match="needs no bridge"):
        _bridge(tmp_path, model, cartesian)
    other_joint = {"tcp": {"kinematics": {"model": str(model), "frame": "end_effector",
                                          "joints": {**{n: f"robot:panda0_joint{i}" for i, n in enumerate(JOINTS[:6], 1)},
                                                     "wrist_roll.pos": "robot:panda0_joint7"}}}}
    with pytest.raises(BridgeError, match=r"observation lacks \['wrist_roll.pos'\].*joint_7.pos"):
        _bridge(tmp_path, model, other_joint)
    with pytest.raises(BridgeError, match="--robot.inner"):
        MimicPlayEEBridge(MimicPlayEEBridgeConfig(id="arm", calibration_dir=tmp_path,
                                                  layout=str(write_layout(tmp_path, franka_layout(model)))))
    with pytest.raises(BridgeError, match="no_such_robot"):
        _bridge(tmp_path, model, inner={"type": "no_such_robot"})

    # A wrong zero puts a reading beyond the model's limits: refused at connect, before any action.
    with pytest.raises(BridgeError, match=r"joint_4.pos.*outside the model's joint limits"):
        _bridge(tmp_path, model, {"tcp": {"kinematics": {**franka_layout(model)["tcp"]["kinematics"],
                                                          "zeros_rad": {"joint_4.pos": 3.0}}}})
    with pytest.raises(BridgeError, match="PYTHONPATH"):
        _bridge(tmp_path, model, inner_module="no_such_module_here")
    with pytest.raises(ValueError, match="must be positive.*ik_damping"):
        MimicPlayEEBridgeConfig(ik_damping=0.0)

    bridge = _bridge(tmp_path, model)
    bridge.inner.joints[2] = float("nan")
    with pytest.raises(ValueError, match="joint_3.pos' is nan.*cannot be computed"):
        bridge.get_observation()
    bridge.inner.joints[2] = home_degrees()[2]
    with pytest.raises(ValueError, match="non-finite action.*nothing was sent"):
        bridge.send_action(_action(dy=float("nan")))
    with pytest.raises(ValueError, match="or a pose target.*DAgger"):  # a teleoperator's joint targets
        bridge.send_action({n: 0.0 for n in (*JOINTS, GRIPPER)})
    pose = {n: v for n, v in bridge.get_observation().items() if n.endswith(".pos")}
    with pytest.raises(ValueError, match="invalid pose target"):
        bridge.send_action({**pose, "tcp_qw.pos": 0.0, "tcp_qx.pos": 0.0, "tcp_qy.pos": 0.0, "tcp_qz.pos": 0.0})
    assert bridge.inner.sent == []


def test_lerobots_return_to_the_start_pose_is_followed(tmp_path, model):
    """lerobot-rollout returns the arm to where it started by sending the first observation's `.pos`
    values, interpolated linearly (quaternion components included), as actions."""
    from types import SimpleNamespace

    scales = CM_STEPS
    bridge = _bridge(tmp_path, model, {"world_from_robot": WORLD_FROM_BASE, "action": scales})
    initial = {n: v for n, v in bridge.get_observation().items() if n.endswith(".pos")}  # LeRobot's first reading
    start, start_rotation = _tcp(bridge)
    for _ in range(6):
        bridge.send_action(_action(dx=1.0, dy=-0.5, drz=1.0, gripper=-1.0))
    moved, moved_rotation = _tcp(bridge)
    assert np.linalg.norm(moved - start) > 0.05 and bridge.inner.gripper < 1.0
    turns = []

    def send_and_measure(action):
        sent = bridge.send_action(action)
        turns.append(_tcp(bridge)[1])
        return sent

    robot = SimpleNamespace(get_observation=bridge.get_observation, send_action=send_and_measure)
    _lerobot_return(robot, initial, duration_s=0.3)
    back, back_rotation = _tcp(bridge)
    # The wrist turns back along the short way: no orientation on the way is off the arc between the
    # two (with LeRobot's linear quaternion interpolation taken as given, the sum reached 3.6 rad).
    way = (moved_rotation * start_rotation.inv()).magnitude()
    assert len(turns) == 15 and way > 0.5
    assert max((r * start_rotation.inv()).magnitude() + (r * moved_rotation.inv()).magnitude() for r in turns) < way + 0.02
    np.testing.assert_allclose(back, start, atol=1e-3)
    assert (back_rotation * start_rotation.inv()).magnitude() < 0.01
    assert bridge.get_observation()["gripper_opening.pos"] == pytest.approx(initial["gripper_opening.pos"], abs=1e-6)
    # A second return at once (an episodic reset, then the end of the run) keeps the arm there.
    turns.clear()
    _lerobot_return(robot, initial, duration_s=0.1)
    assert len(turns) == 5 and max((r * start_rotation.inv()).magnitude() for r in turns) < 0.01
    np.testing.assert_allclose(_tcp(bridge)[0], start, atol=1e-3)
    # The policy's next action starts from the measured pose, not from the target before the return.
    bridge.send_action(_action(dx=1.0))
    np.testing.assert_allclose(_tcp(bridge)[0] - start, [0.01, 0.0, 0.0], atol=1e-3)


def test_the_return_leads_to_lerobots_first_reading_not_to_the_bridges_own(tmp_path, model, monkeypatch):
    """A real arm's readings differ between the bridge's reading inside connect() and the first
    observation LeRobot takes after it (noise, settling): the way back is LeRobot's, so every target
    of the return must still be recognised as on it (else its quaternion is taken as interpolated)."""
    from lerobot_mimicplay.record.ee_bridge import MimicPlayEEBridge

    bridge = _bridge(tmp_path, model, {"action": CM_STEPS})
    bridge.inner.joints += 0.3  # degrees: the arm settled after connect
    initial = {n: v for n, v in bridge.get_observation().items() if n.endswith(".pos")}
    for _ in range(4):
        bridge.send_action(_action(dx=1.0, drz=1.0))
    recognised = []
    original = MimicPlayEEBridge._return_rotation
    monkeypatch.setattr(MimicPlayEEBridge, "_return_rotation",
                        lambda self, values: recognised.append(original(self, values)) or recognised[-1])
    _lerobot_return(bridge, initial, duration_s=0.2)
    assert len(recognised) >= 10 and all(r is not None for r in recognised[-10:])
    back = bridge.get_observation()
    np.testing.assert_allclose([back[n] for n in ("tcp_x.pos", "tcp_y.pos", "tcp_z.pos")],
                               [initial[n] for n in ("tcp_x.pos", "tcp_y.pos", "tcp_z.pos")], atol=1e-3)


URDF = """<robot name="arm">
  <link name="base"/>
  <link name="link1"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tcp"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="link1"/><child link="tcp"/><origin xyz="0.5 0 0"/></joint>
</robot>"""


def test_urdf_models_keep_their_fixed_tcp_link_and_joint_zeros_and_directions_apply(tmp_path):
    """MuJoCo's URDF import would merge the `tcp` link (on a fixed joint) into its parent."""
    from lerobot_mimicplay.record.kinematics import MujocoKinematics

    path = tmp_path / "arm.urdf"
    path.write_text(URDF)
    plain = MujocoKinematics(path, ["shoulder"], "tcp", units="deg")
    positions, _ = plain.poses(np.array([[90.0]]))
    np.testing.assert_allclose(positions[0], [0.0, 0.5, 0.0], atol=1e-9)
    # A driver whose zero is the model's +90 degrees and that counts the other way round.
    shifted = MujocoKinematics(path, ["shoulder"], "tcp", units="deg", directions=[-1.0], zeros_rad=[np.pi / 2])
    positions, rotations = shifted.poses(np.array([[90.0]]))  # model angle 0
    np.testing.assert_allclose(positions[0], [0.5, 0.0, 0.0], atol=1e-9)
    target = Rotation.from_euler("z", 45, degrees=True)
    solved = shifted.solve(np.array([90.0]), target.apply([0.5, 0.0, 0.0]), target.as_matrix())
    np.testing.assert_allclose(solved, [45.0], atol=0.02)  # model angle 45 degrees is the driver's 90 - 45
    reached, _ = shifted.poses(solved[None])
    np.testing.assert_allclose(reached[0], target.apply([0.5, 0.0, 0.0]), atol=1e-4)  # the solve's tolerance
    # No joint moves more than max_step per solve.
    capped = shifted.solve(np.array([90.0]), target.apply([0.5, 0.0, 0.0]), target.as_matrix(), max_step=0.1)
    np.testing.assert_allclose(capped, [90.0 - np.degrees(0.1)], atol=1e-6)
    assert shifted.residual[0] > 0.1
