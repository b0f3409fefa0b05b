"""The simulated Franka kitchen (MuJoCo, gymnasium) and its LeRobot `EnvConfig`."""
