"""Robot backends, one module each: sim (MuJoCo), dynamixel, feetech, ur.

Nothing is imported here: ``robots.registry.make_robot`` imports the one backend a
config asks for, so a missing hardware SDK only matters to the backend that needs it.
"""
