"""The rigid nose cap of the built-in sector model (fe.cap_ring, ``structure.nose_cap``): the top
node row moves rigidly, the penalty is converged, six clean rigid modes remain, mass unchanged."""
import dataclasses

import numpy as np
import pytest

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.structure import modes as md
from plfsep_mb.physics.structure.build import _inputs, fe_params_from_case
from plfsep_mb.physics.structure.fe import RIGID_CAP_FACTOR, build_sector_fe
from plfsep_mb.physics.structure.interp import rigid_extension

COARSE = ("structure.elements_circumferential=8", "structure.elements_meridional=20")


@pytest.fixture(scope="module")
def params():
    return fe_params_from_case(load_case("titan4-flight", COARSE))


@pytest.fixture(scope="module")
def models(params):
    """FE models by cap factor: 0 (free top edge), the default, and 10x the default."""
    return {f: build_sector_fe(dataclasses.replace(params, cap_factor=f))
            for f in (0.0, RIGID_CAP_FACTOR, 10 * RIGID_CAP_FACTOR)}


def _relieved(fe, F):
    """Inertia-relief static deflections (6n, k) of the full FE under loads F (6n, k)."""
    _, cg, _ = md.rigid_mass_properties(fe.M, fe.coords)
    P = md.rigid_body_modes(fe.coords, cg)
    P = P @ np.linalg.inv(np.linalg.cholesky(P.T @ (fe.M @ P))).T
    N = fe.K.shape[0]
    return md.attachment_modes(fe.K, fe.M, P, np.zeros((N, 0)), np.ones(0), F,
                               md.clamp_dofs(P, len(fe.coords)))[1]


def _top_nodes(fe):
    nc = fe.info["n_circ"] + 1
    return (fe.info["n_rows"] - 1) * nc + np.arange(nc)


def _rigid_fit_residual(fe, u):
    """Largest translation of the top row off its least-squares rigid motion (6 DOFs per node),
    over the row's largest translation."""
    top = _top_nodes(fe)
    R = md.rigid_body_modes(fe.coords[top], fe.coords[top].mean(axis=0))
    ut = u.reshape(-1, 6)[top].ravel()
    res = ut - R @ np.linalg.lstsq(R, ut, rcond=None)[0]
    return np.abs(res.reshape(-1, 6)[:, :3]).max() / np.abs(ut.reshape(-1, 6)[:, :3]).max()


def _opening_load(fe):
    """Unit separation forces at the top joint node of both edges (the nose edge pulled open)."""
    F = md.joint_load_vectors(fe.K.shape[0], fe.joint_nodes, fe.joint_dirs)
    n0 = len(fe.joint_nodes[0])
    return F[:, [n0 - 1, 2 * n0 - 1]].sum(axis=1)[:, None]


def test_rigid_cap_moves_the_top_row_rigidly(models):
    # Static inertia-relief deflection under the nose edge pulled open: the top row's motion off
    # its best rigid fit is 1/factor small with the cap (achieved 4.5e-6), against 2.5e-3 for the
    # free top edge (its frame bends).
    free = _rigid_fit_residual(models[0.0], _relieved(models[0.0], _opening_load(models[0.0])))
    fe = models[RIGID_CAP_FACTOR]
    rigid = _rigid_fit_residual(fe, _relieved(fe, _opening_load(fe)))
    print(f"\ntop-row rigid-fit residual: free {free:.2e}, rigid cap {rigid:.2e}")
    assert rigid < 4e-5                  # achieved 4.5e-6
    assert free > 100 * rigid            # the measure sees the free edge's bending (2.5e-3)


def test_cap_penalty_is_converged(models):
    # x10 on the penalty moves the lowest six elastic frequencies (achieved 1.7e-5) and the joint
    # nodes' static flexibility in their separation directions (achieved 4.6e-5) by < 4e-4.
    def response(fe):
        lam = md.normal_modes(fe.K, fe.M, 15.0)[0][6:12]
        F = md.joint_load_vectors(fe.K.shape[0], fe.joint_nodes, fe.joint_dirs)
        return np.sqrt(lam), np.einsum("ij,ij->j", F, _relieved(fe, F))

    (w1, g1), (w2, g2) = response(models[RIGID_CAP_FACTOR]), response(models[10 * RIGID_CAP_FACTOR])
    dw, dg = np.abs(w2 / w1 - 1).max(), np.abs(g2 / g1 - 1).max()
    print(f"\npenalty x10: frequencies {dw:.2e}, joint flexibility {dg:.2e}")
    assert dw < 4e-4 and dg < 4e-4


def test_rigid_cap_keeps_six_clean_rigid_modes_and_the_mass(models, params):
    # The penalty's round-off lifts the zero-energy modes: rigid / first elastic frequency 9.8e-5
    # (free top edge 5.6e-6), within modal_model's 1e-3 check; mass properties from M unchanged
    # (the ring is massless): equal to round-off (achieved 0 / 0 / 0).
    fe = models[RIGID_CAP_FACTOR]
    mm = md.modal_model(fe, 250.0, 0.02)
    assert mm.info["rigid_to_first_elastic"] < 1e-3
    assert mm.n_attachment == 2 * len(fe.joint_nodes[0])
    m0, c0, i0 = md.rigid_mass_properties(models[0.0].M, models[0.0].coords)
    m1, c1, i1 = md.rigid_mass_properties(fe.M, fe.coords)
    assert abs(m1 - m0) <= 1e-12 * m0
    assert np.abs(c1 - c0).max() <= 1e-12 and np.abs(i1 - i0).max() <= 1e-12 * np.abs(i0).max()


def test_nose_cap_key_selects_the_cap_and_free_keeps_its_cache_key():
    rigid = load_case("titan4-flight", COARSE)
    free = load_case("titan4-flight", (*COARSE, "structure.nose_cap=free"))
    assert fe_params_from_case(rigid).cap_factor == RIGID_CAP_FACTOR
    assert fe_params_from_case(free).cap_factor == 0.0
    # the free cap's modal-cache key is the one it had before the key existed
    assert "cap_factor" not in _inputs(free)[0]["builtin"]
    assert _inputs(rigid)[0]["builtin"]["cap_factor"] == RIGID_CAP_FACTOR


def test_cap_joint_line_moves_with_the_top_rail_node(models):
    # The joint on the cap (s > s_top) follows the rigid cap, u(x) = u_top + theta_top x (x - x_top)
    # with the top rail node's own translation and rotation DOFs from a static FE solve; the
    # coupled model gets it from the top row's vertex translations alone (interp.rigid_extension,
    # as run.simulate.joint_node_fields does): they agree to the row's rigidity (achieved 3.0e-5 of
    # the cap points' largest displacement).
    fe = models[RIGID_CAP_FACTOR]
    U = _relieved(fe, _opening_load(fe))[:, 0].reshape(-1, 6)
    top, node = _top_nodes(fe), fe.joint_nodes[0][-1]
    x_top = fe.coords[node]
    th = np.linspace(0.0, 1.0, 5)[1:]                         # cap points on the edge-0 meridian
    cap = x_top + np.column_stack([-0.4 * th, np.zeros(4), 0.5 * th])
    exact = U[node, :3] + np.cross(U[node, 3:], cap - x_top)
    fitted = (rigid_extension(fe.coords[top], x_top, cap) @ U[top, :3].ravel()).reshape(-1, 3)
    err = np.abs(fitted - exact).max() / np.abs(exact).max()
    print(f"\ncap joint line: rim fit against the top node's rotation {err:.2e}")
    assert err < 3e-4
