"""The separation joint: the rivet shear law from test data (the bellows and the joint kinematics are in core.push)."""
