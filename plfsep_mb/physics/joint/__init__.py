"""The separation joint: rivet shear law, bellows, joint kinematics."""
