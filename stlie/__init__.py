"""stlie-teleop: latency compensation for robot teleoperation.

The operator's arm chain is forecast ahead by the measured link latency with the
spatio-temporal hierarchical recurrent network (ST-HRN) of Hu et al. (ECAI 2020),
working on so(3) rotations between neighbouring bones.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
