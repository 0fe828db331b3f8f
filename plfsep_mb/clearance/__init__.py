"""Clearance and recontact (DESIGN 2.6), by tier: geometry (exact signed distances to the vehicle
solids of revolution), bounds (elastic and speed bounds), distances (the clearance model and coal
queries), certification (certify: the certified verdict, a state machine over the pairs), run_check (the observer of
a run). Dependencies point down: run_check → certification → distances → {geometry, bounds}."""

from plfsep_mb.clearance.bounds import (elastic_bound, modal_displacement, modal_energy_envelope, mode_shape_max,
                                        point_speed_bound, torque_free_omega_bound)
from plfsep_mb.clearance.certification import VERDICTS, CertifiedClearance, State, certify, facet_sagitta
from plfsep_mb.clearance.distances import (ClearanceModel, PairDistances, banded_bound, distances, distances_detailed,
                                           sector_meshes_from_case)
from plfsep_mb.clearance.geometry import (RevolutionBody, booster_body, mesh_revolution_distance, payload_body,
                                          revolution_sd)

__all__ = ["VERDICTS", "CertifiedClearance", "ClearanceModel", "PairDistances", "RevolutionBody", "State",
           "banded_bound", "booster_body", "certify", "distances", "distances_detailed", "elastic_bound",
           "facet_sagitta", "mesh_revolution_distance", "modal_displacement", "modal_energy_envelope",
           "mode_shape_max", "payload_body", "point_speed_bound", "revolution_sd", "sector_meshes_from_case",
           "torque_free_omega_bound"]
