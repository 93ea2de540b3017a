"""The pybullet station: Panda with the fin-ray gripper, wrist F/T sensor, container, staging area."""
