"""Robot side of the compensator: the robot protocol, backends, retargeting and safety."""

from robots.robot import JointState, Robot, RobotBase

__all__ = ["JointState", "Robot", "RobotBase"]
