"""ODrive CANSimple (firmware 0.6) subset: the DBC and the codec built on it."""
