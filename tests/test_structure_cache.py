"""Disk cache of modal models keyed by the structural inputs (plfsep_mb.physics.structure.cache)."""
import dataclasses

import numpy as np
import pytest

from plfsep_mb.physics.structure import cache
from plfsep_mb.physics.structure.fe import build_sector_fe
from plfsep_mb.physics.structure.modes import modal_model

from test_structure_modes import panel


def test_cache_miss_hit_and_rebuild_on_changed_input(tmp_path, monkeypatch):
    # DESIGN 3: "The modal model of a sector is cached on disk, keyed by its inputs".
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path))
    p = panel(8, 4)
    calls = []

    def builder(params, zeta):
        def build():
            calls.append(1)
            return modal_model(build_sector_fe(params), 250.0, zeta)
        return build

    inputs = {"builtin": dataclasses.asdict(p), "cutoff_hz": 250.0, "damping_ratio": 0.02}
    mm1, hit1 = cache.cached(inputs, builder(p, 0.02))
    mm2, hit2 = cache.cached(inputs, builder(p, 0.02))
    assert (hit1, hit2, len(calls)) == (False, True, 1)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    for f in dataclasses.fields(mm1):
        a, b = getattr(mm1, f.name), getattr(mm2, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        elif isinstance(a, tuple) and a and isinstance(a[0], np.ndarray):
            assert all(np.array_equal(x, y) for x, y in zip(a, b)), f.name
    assert mm2.n_normal == mm1.n_normal and mm2.mass == mm1.mass
    # any changed input rebuilds: a material value, a damping ratio
    p2 = dataclasses.replace(p, areal_mass=p.areal_mass * 1.01)
    _, hit3 = cache.cached({**inputs, "builtin": dataclasses.asdict(p2)}, builder(p2, 0.02))
    _, hit4 = cache.cached({**inputs, "damping_ratio": 0.03}, builder(p, 0.03))
    assert (hit3, hit4, len(calls)) == (False, False, 3)
    assert cache.input_key(inputs) != cache.input_key({**inputs, "cutoff_hz": 250.0 + 1e-9})


def test_loaded_model_is_immutable(tmp_path):
    mm = modal_model(build_sector_fe(panel(8, 4)), 250.0, 0.02)
    cache.save(mm, tmp_path / "m.npz")
    mm2 = cache.load(tmp_path / "m.npz")
    with pytest.raises(ValueError):
        mm2.omega[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        mm2.mass = 1.0
