"""Recontact: exact distances, bounds and the certified clearance check of a run."""
