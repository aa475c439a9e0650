"""Robot side of the bus: CANSimple codec, buses, axes, torque model, odometry, loop, daemon."""
