"""Sector structural model (DESIGN 2.4, paper Eqs 8-15).

fe        built-in shell/beam FE of a sector (pyfe3d Quad4 + BeamC) -> sparse K, M
external  import of M, K, node coordinates, DOF map, joint nodes (NPZ / Matrix Market)
modes     free-free normal modes, six rigid modes, inertia-relief attachment modes,
          reduced model (Eqs 11-13) -> immutable ModalModel
interp    cubic-spline map joint nodes -> rivets / gas cells, transpose for forces
cache     on-disk cache of ModalModel keyed by the structural inputs
build     Case -> plain parameters -> ModalModel (through the cache)
report    the `plfsep modes` job (modes.json, mode-shape PNGs)

Get a model: ``plfsep_mb.physics.structure.build.modal_model_from_case(load_case("titan4-flight"))``.
"""
