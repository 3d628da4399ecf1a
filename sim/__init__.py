"""Stand-ins for the physical world: MuJoCo arms, network link, servo buses, UR controller."""
