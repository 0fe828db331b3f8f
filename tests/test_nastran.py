"""NASTRAN model import (plfsep_mb.physics.structure.nastran, issue 16): the built-in FE sector
written as OUTPUT4 / DMIG + GRID/CQUAD4 bulk data and read back, unit systems with WTMASS,
CD systems, massless DOFs, a Nastran-written OUTPUT4 file, bad files, the reduced-model export."""
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

pyyeti = pytest.importorskip("pyyeti", reason="the [nastran] extra (pyyeti) is not installed")
from pyyeti.nastran import bulk, op4  # noqa: E402

from plfsep_mb.inputs.case import load_case  # noqa: E402
from plfsep_mb.physics.structure.build import (fe_params_from_case,  # noqa: E402
                                               modal_model_and_hit)
from plfsep_mb.physics.structure.fe import build_sector_fe  # noqa: E402
from plfsep_mb.physics.structure.modes import modal_model  # noqa: E402

# the free nose edge: the rigid cap's penalty ring (fe.cap_ring) lifts the round-off of the exported
# matrices' eigen solution, 2.5e-12 -> 2.5e-10 in the round trip's frequencies, which would hide a
# format error behind the penalty's conditioning
COARSE = ("structure.elements_circumferential=8", "structure.elements_meridional=20",
          "structure.nose_cap=free")
IN, LBF = 0.0254, 4.4482216152605          # SI value of the inch and the pound-force
WTMASS = 1.0 / 386.08858                   # lbf s^2/in per lb (weight units -> mass)
GID0 = 101                                 # GRID IDs: 101, 102, ... (not the node indices)


@pytest.fixture(scope="module")
def case():
    return load_case("titan4-flight", overrides=COARSE)


@pytest.fixture(scope="module")
def fe(case):
    return build_sector_fe(fe_params_from_case(case))


@pytest.fixture(scope="module")
def ref(case, fe):
    return modal_model(fe, case.structure.cutoff, case.structure.damping_ratio)


def real16(v):
    """A real in a 16-character large field with the most digits: NASTRAN's exponent without
    the E (``-1.23456789012+3``) holds 12-13 significant digits, E format only 10."""
    if v == 0:
        return f"{'0.':>16s}"
    for nd in range(15, 0, -1):
        m, e = f"{v:.{nd}e}".split("e")
        text = m + f"{int(e):+d}"
        if len(text) <= 16:
            return f"{text:>16s}"


def write_bulk(path, xyz, quads, cd=None, cords="", params="", faces=True, ids=None):
    """GRID* (large field, 12-13 digits: real16) and CQUAD4 cards of a node set (IDs GID0 + i,
    or ``ids``); ``quads`` index the node set."""
    ids = GID0 + np.arange(len(xyz)) if ids is None else np.asarray(ids)
    with open(path, "w") as fh:
        fh.write("BEGIN BULK\n" + params + cords)
        for g, x in zip(ids, xyz):
            fh.write(f"{'GRID*':<8s}{g:16d}{0:16d}{real16(x[0])}{real16(x[1])}\n"
                     f"{'*':<8s}{real16(x[2])}{0 if cd is None else cd:16d}\n")
        if faces:
            for e, q in enumerate(quads):
                fh.write("CQUAD4,{},1,{},{},{},{}\n".format(e + 1, *(ids[np.asarray(q)])))
        fh.write("ENDDATA\n")


def write_dmig(path, mats, labels):
    """Symmetric (form 6) DMIG cards, upper triangle, free field at full precision: pyyeti's
    ``wtdmig`` punches 10 significant digits as NASTRAN does (see the test below)."""
    with open(path, "w") as fh:
        for name, A in mats.items():
            A = sp.csc_matrix(sp.triu(A))
            fh.write(f"DMIG,{name},0,6,2,0,,,{A.shape[0]}\n")
            for j in range(A.shape[1]):
                lo, hi = A.indptr[j], A.indptr[j + 1]
                if lo == hi:
                    continue
                fields = [name, *map(str, labels[j]), ""]
                for i, v in zip(A.indices[lo:hi], A.data[lo:hi]):
                    fields += [*map(str, labels[i]), repr(float(v)), ""]
                fields = fields[:-1]
                fh.write("DMIG," + ",".join(fields[:8]) + "\n")
                for k in range(8, len(fields), 8):
                    fh.write("," + ",".join(fields[k:k + 8]) + "\n")


def sector_case(tmp_path, model_toml, name="sector"):
    """A case extending the coarse titan4-flight with a [structure.model] NASTRAN table."""
    text = ('extends = "titan4-flight"\n[structure]\nelements_circumferential = 8\n'
            'elements_meridional = 20\n[structure.model]\n' + model_toml)
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return load_case(p)


def nastran_spec(tmp_path, model_toml, name="spec"):
    """The plain NastranSpec of a sector case's [structure.model] table."""
    from plfsep_mb.physics.structure.build import nastran_spec_from_case
    return nastran_spec_from_case(sector_case(tmp_path, model_toml, name))


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) / np.asarray(b) - 1.0)))


def test_op4_binary_ascii_and_dmig_round_trip_frequencies(tmp_path, monkeypatch, case, fe, ref):
    # Issue 16 "round trip": the built-in sector as OUTPUT4 (binary, ASCII, sparse BIGMAT and
    # dense) and as DMIG (full-precision free field) + GRID*/CQUAD4 bulk -> the same final
    # frequencies to 1e-8. Measured: 2.5e-12 for all three (GRID* coordinates 12-13 digits).
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path / "cache"))
    write_bulk(tmp_path / "sector.bdf", fe.coords, fe.quads)
    op4.write(str(tmp_path / "bin.op4"), {"KAA": fe.K, "MAA": fe.M}, binary=True, sparse="bigmat")
    op4.write(str(tmp_path / "asc.op4"), {"KGG": fe.K.toarray(), "MGG": fe.M.toarray()},
              binary=False)
    n = len(fe.coords)
    labels = np.column_stack([np.repeat(GID0 + np.arange(n), 6), np.tile(np.arange(1, 7), n)])
    write_dmig(tmp_path / "sector.pch", {"KAAX": fe.K, "MAAX": fe.M}, labels)
    joints = "joint_grids_0 = {}\njoint_grids_1 = {}\n".format(
        *(list(map(int, GID0 + j)) for j in fe.joint_nodes))
    errs = {}
    for name in ("bin.op4", "asc.op4", "sector.pch"):
        c = sector_case(tmp_path, f'matrices = "{name}"\nbulk = "sector.bdf"\n' + joints)
        mm, hit = modal_model_and_hit(c)
        assert not hit and mm.n_modes == ref.n_modes
        errs[name] = rel(mm.omega, ref.omega)
        assert np.allclose(mm.vertices, ref.vertices, atol=1e-9)
    # the geometric joint rule (nodes on the edge meridians) finds the same joint nodes
    c = sector_case(tmp_path, 'matrices = "bin.op4"\nbulk = "sector.bdf"\n', "rule")
    mm, _ = modal_model_and_hit(c)
    assert all(np.array_equal(a, b) for a, b in zip(mm.joint_nodes, ref.joint_nodes))
    print("\nround-trip max relative frequency error:", {k: f"{v:.1e}" for k, v in errs.items()})
    assert max(errs.values()) < 2.5e-11


def test_sixteen_character_dmig_punch_limits_agreement(tmp_path, case, fe, ref):
    # NASTRAN's DMIG* large field holds 16 characters: pyyeti's wtdmig (as NASTRAN's punch)
    # writes 10 significant digits (E format), real16's E-less exponent 12-13. K rounded at
    # 5e-11 (5e-13) of its entries lifts the rigid modes to 0.016 Hz (1e-3 Hz) and moves the
    # normal-mode frequencies by 2.6e-6 (2.9e-8), measured: the eigenvalues of the rounded
    # matrices themselves (first-order perturbation of the shell's cancelling membrane
    # stiffness), so OUTPUT4 (binary or 16-digit ASCII) is the export the README recommends.
    # The final modes move no more than the normal ones: the attachment solve refines away
    # the support reactions of the not-quite-zero rigid modes (before that fix: 7.6e-4).
    import pandas as pd
    from plfsep_mb.physics.structure.nastran import load_nastran
    n = len(fe.coords)
    lab = pd.MultiIndex.from_arrays([np.repeat(GID0 + np.arange(n), 6), np.tile(np.arange(1, 7), n)])
    bulk.wtdmig(str(tmp_path / "p10.pch"), {"KAAX": pd.DataFrame(fe.K.toarray(), lab, lab),
                                            "MAAX": pd.DataFrame(fe.M.toarray(), lab, lab)})
    write_dmig16(tmp_path / "p13.pch", {"KAAX": fe.K, "MAAX": fe.M}, np.asarray(list(lab)))
    write_bulk(tmp_path / "sector.bdf", fe.coords, fe.quads)
    errs = {}
    for name in ("p10.pch", "p13.pch"):
        g = load_nastran(nastran_spec(tmp_path, f'matrices = "{name}"\nbulk = "sector.bdf"\n'))
        mm = modal_model(g, case.structure.cutoff, case.structure.damping_ratio, rigid_ratio=0.02)
        errs[name] = (rel(mm.normal_frequencies_hz, ref.normal_frequencies_hz),
                      rel(mm.omega, ref.omega))
    print("\nDMIG* (normal, final modes): " + ", ".join(f"{k} {a:.1e}, {b:.1e}"
                                                      for k, (a, b) in errs.items()))
    (n10, f10), (n13, f13) = errs["p10.pch"], errs["p13.pch"]
    assert n10 < 3e-5 and n13 < 3e-7                   # measured 2.6e-6, 2.9e-8
    assert f10 < 1.1 * n10 and f13 < 1.1 * n13         # measured ratios 1.000, 1.000
    # The round trip itself is lossless: the matrices the 16-character punch holds (each entry
    # rounded as real16 writes it), written exactly as binary OUTPUT4, give the same final
    # frequencies as the DMIG* import to 1e-8 (measured 1e-13 .. 1e-12): the 2.9e-8 above is
    # the file's precision, not the reader's.
    rounded = {name: _rounded_as_real16(A) for name, A in (("KAA", fe.K), ("MAA", fe.M))}
    op4.write(str(tmp_path / "r13.op4"), rounded, binary=True, sparse="bigmat")
    g = load_nastran(nastran_spec(tmp_path, 'matrices = "r13.op4"\nbulk = "sector.bdf"\n', "r13"))
    mm_r = modal_model(g, case.structure.cutoff, case.structure.damping_ratio, rigid_ratio=0.02)
    g = load_nastran(nastran_spec(tmp_path, 'matrices = "p13.pch"\nbulk = "sector.bdf"\n', "p13"))
    mm_p = modal_model(g, case.structure.cutoff, case.structure.damping_ratio, rigid_ratio=0.02)
    lossless = rel(mm_p.omega, mm_r.omega)
    print(f"DMIG* 13 digits against the same rounded matrices as OUTPUT4: {lossless:.1e}")
    assert lossless < 1e-8


def _rounded_as_real16(A):
    """A sparse matrix with every entry replaced by the value its real16 field holds."""
    A = sp.csc_matrix(A, copy=True)
    A.data = np.array([float(_parse_real16(real16(v))) for v in A.data])
    return A


def _parse_real16(text):
    """NASTRAN real without the E (``-1.2345+3``) -> float."""
    t = text.strip()
    for k in range(len(t) - 1, 0, -1):
        if t[k] in "+-" and t[k - 1] not in "eE":
            return float(t[:k] + "e" + t[k:])
    return float(t)


def write_dmig16(path, mats, labels):
    """Symmetric DMIG in the large field (``DMIG*``, 16-character fields, real16 values)."""
    with open(path, "w") as fh:
        for name, A in mats.items():
            A = sp.csc_matrix(sp.triu(A))
            fh.write(f"{'DMIG':<8s}{name:<8s}{0:8d}{6:8d}{2:8d}{0:8d}{0:8d}{'':8s}"
                     f"{A.shape[0]:8d}\n")
            for j in range(A.shape[1]):
                lo, hi = A.indptr[j], A.indptr[j + 1]
                if lo < hi:
                    fh.write(f"{'DMIG*':<8s}{name:<16s}{labels[j][0]:16d}{labels[j][1]:16d}\n")
                for i, v in zip(A.indices[lo:hi], A.data[lo:hi]):
                    fh.write(f"{'*':<8s}{labels[i][0]:16d}{labels[i][1]:16d}{real16(v)}\n")


def _joints_toml(fe):
    return "joint_grids_0 = {}\njoint_grids_1 = {}\n".format(
        *(list(map(int, GID0 + j)) for j in fe.joint_nodes))


def test_inch_pound_wtmass_cd_system_and_massless_rotations(tmp_path, monkeypatch, case, fe, ref):
    # Issue 16: (a) the model in in, lbf, s with the mass in weight units and PARAM,WTMASS ->
    # same frequencies to 1e-10 (measured 4.4e-12; before the attachment solve's refinement
    # 1.4e-10); (b) displacement components in a cylindrical CD system (CORD2C) -> same
    # frequencies (measured 7.4e-12), and in a spherical one (CORD2S, 4.0e-12); (c) lumped
    # translational mass with massless rotations, condensed statically, against ARPACK on
    # the uncondensed g-set (measured 0.9e-10 .. 5.1e-10: the ARPACK reference varies by run).
    from plfsep_mb.physics.structure.nastran import load_nastran, unit_scales
    import scipy.sparse.linalg as spla
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path / "cache"))
    n = len(fe.coords)
    comp = np.tile(np.arange(6), n)
    f, d = unit_scales(comp, IN, LBF)
    K_ip = sp.diags(1 / f) @ fe.K @ sp.diags(d)
    M_ip = sp.diags(1 / f) @ fe.M @ sp.diags(d) / WTMASS
    write_bulk(tmp_path / "ip.bdf", fe.coords / IN, fe.quads, params=f"PARAM,WTMASS,{WTMASS!r}\n")
    op4.write(str(tmp_path / "ip.op4"), {"KAA": K_ip, "MAA": M_ip}, binary=False, sparse="bigmat")
    c = sector_case(tmp_path, 'matrices = "ip.op4"\nbulk = "ip.bdf"\nunits = "in, lbf, s"\n'
                    'wtmass = "bulk"\n' + _joints_toml(fe), "ip")
    mm, _ = modal_model_and_hit(c)
    e_ip = rel(mm.omega, ref.omega)
    assert abs(mm.mass / ref.mass - 1) < 1e-12 and mm.info["wtmass"] == WTMASS
    # (b) cylindrical CD: u_cd = A^T u_basic per node, A = (e_r, e_theta, e_z) at the node
    th = np.arctan2(fe.coords[:, 1], fe.coords[:, 0])
    blocks = []
    for t in th:
        A = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1.0]])
        blocks += [A, A]
    A = sp.block_diag(blocks, format="csr")
    cord = "CORD2C,7,0,0.,0.,0.,0.,0.,1.,\n,1.,0.,0.\n"
    write_bulk(tmp_path / "cd.bdf", fe.coords, fe.quads, cd=7, cords=cord)
    op4.write(str(tmp_path / "cd.op4"), {"KAA": A.T @ fe.K @ A, "MAA": A.T @ fe.M @ A})
    c = sector_case(tmp_path, 'matrices = "cd.op4"\nbulk = "cd.bdf"\n' + _joints_toml(fe), "cd")
    mm_cd, _ = modal_model_and_hit(c)
    e_cd = rel(mm_cd.omega, ref.omega)
    # (b') spherical CD (CORD2S, origin 1 m below the base): u_cd = (e_R, e_theta, e_phi)^T u
    o = np.array([0.0, 0.0, -1.0])
    blocks = []
    for x in fe.coords:
        r_ = x - o
        th_, ph_ = np.arctan2(np.hypot(r_[0], r_[1]), r_[2]), np.arctan2(r_[1], r_[0])
        S = np.array([[np.sin(th_) * np.cos(ph_), np.cos(th_) * np.cos(ph_), -np.sin(ph_)],
                      [np.sin(th_) * np.sin(ph_), np.cos(th_) * np.sin(ph_), np.cos(ph_)],
                      [np.cos(th_), -np.sin(th_), 0.0]])
        blocks += [S, S]
    S = sp.block_diag(blocks, format="csr")
    write_bulk(tmp_path / "sph.bdf", fe.coords, fe.quads, cd=8,
               cords="CORD2S,8,0,0.,0.,-1.,0.,0.,0.,\n,1.,0.,-1.\n")
    op4.write(str(tmp_path / "sph.op4"), {"KAA": S.T @ fe.K @ S, "MAA": S.T @ fe.M @ S})
    c = sector_case(tmp_path, 'matrices = "sph.op4"\nbulk = "sph.bdf"\n' + _joints_toml(fe), "sph")
    e_sph = rel(modal_model_and_hit(c)[0].omega, ref.omega)
    # (c) lumped mass: translational row sums of the consistent M, rotations massless
    Md = np.asarray(fe.M.sum(axis=1)).ravel().reshape(n, 6)
    Md[:, 3:] = 0.0
    assert Md[:, :3].min() > 0
    ML = sp.diags(Md.ravel(), format="csr")
    op4.write(str(tmp_path / "lm.op4"), {"KGG": fe.K, "MGG": ML})
    write_bulk(tmp_path / "plain.bdf", fe.coords, fe.quads)
    g = load_nastran(nastran_spec(tmp_path, 'matrices = "lm.op4"\nbulk = "plain.bdf"\n'
                                  + _joints_toml(fe)))
    n_joint = sum(len(j) for j in fe.joint_nodes)
    assert g.info["condensed_massless_dofs"] == 3 * n
    assert g.K.shape[0] == 3 * n and g.dofs is not None
    mm_l = modal_model(g, case.structure.cutoff, 0.02)
    lam = spla.eigsh(fe.K, k=26, M=ML, sigma=-1.0, which="LM", tol=1e-13)[0]
    f_ref = np.sqrt(np.sort(lam)[6:]) / (2 * np.pi)
    e_l = rel(mm_l.normal_frequencies_hz[:20], f_ref[:20])
    print(f"\ninch-pound + WTMASS {e_ip:.1e}; cylindrical CD {e_cd:.1e}; spherical CD "
          f"{e_sph:.1e}; massless rotations "
          f"condensed ({3 * n} DOFs, {n_joint} joint nodes) {e_l:.1e}")
    assert e_ip < 4e-11 and e_cd < 7e-11 and e_sph < 4e-11 and e_l < 2e-9


def test_aset_model_with_separate_mesh_file(tmp_path, case, fe, ref):
    # Issue 16 "reduced models that keep only some nodes": the sector Guyan-reduced (Guyan
    # 1965) onto an a-set of the joint nodes and every other node of every other row (KAA,
    # MAA in OUTPUT4, rows from a DOF list file), its GRIDs alone in the bulk file, the whole
    # surface (all GRIDs, CQUAD4) in a separate mesh file. Checks: the import gives back the
    # reduced K, M on the a-set DOFs (measured 0 .. 1e-16 of max) and the coordinates; the
    # surface keeps every vertex, those outside the a-set move rigidly (zero elastic shape);
    # Guyan frequencies bound the full model's from above (Rayleigh-Ritz), by <= 2.2 % here.
    import scipy.sparse.linalg as spla
    from plfsep_mb.physics.structure.nastran import load_nastran
    n, nc = len(fe.coords), 9                         # 9 nodes per ring (8 elements)
    row, col = np.divmod(np.arange(n), nc)
    joint = np.zeros(n, bool)
    joint[np.concatenate(fe.joint_nodes)] = True
    a_nodes = np.flatnonzero(joint | ((row % 2 == 0) & (col % 2 == 0)))
    a = (6 * a_nodes[:, None] + np.arange(6)).ravel()
    o = np.setdiff1d(np.arange(6 * n), a)
    K, M = fe.K.tocsc(), fe.M.tocsc()
    G = np.zeros((6 * n, len(a)))                     # u = G u_a: static modes of the o-set
    G[a] = np.eye(len(a))
    G[o] = -spla.splu(K[o][:, o]).solve(K[o][:, a].toarray())
    Kg, Mg = G.T @ (K @ G), G.T @ (M @ G)
    Kg, Mg = sp.csr_matrix(0.5 * (Kg + Kg.T)), sp.csr_matrix(0.5 * (Mg + Mg.T))
    op4.write(str(tmp_path / "aset.op4"), {"KAA": Kg, "MAA": Mg})
    (tmp_path / "aset.dofs").write_text("".join(f"{GID0 + i} {c}\n" for i in a_nodes
                                                for c in range(1, 7)))
    write_bulk(tmp_path / "aset.bdf", fe.coords[a_nodes], None, faces=False, ids=GID0 + a_nodes)
    write_bulk(tmp_path / "surface.bdf", fe.coords, fe.quads)
    g = load_nastran(nastran_spec(tmp_path, 'matrices = "aset.op4"\nbulk = "aset.bdf"\n'
                                  'mesh = "surface.bdf"\ndofs = "aset.dofs"\n' + _joints_toml(fe)))
    assert g.K.shape[0] == len(a) and len(g.coords) == n and np.array_equal(g.quads, fe.quads)
    assert np.array_equal(g.dofs, np.column_stack([np.repeat(a_nodes, 6),
                                                   np.tile(np.arange(6), len(a_nodes))]))
    e = max(abs(g.K - Kg).max() / abs(Kg).max(), abs(g.M - Mg).max() / abs(Mg).max())
    assert np.abs(g.coords - fe.coords).max() < 1e-10        # GRID* 12-13 digits: measured 4e-12
    mm = modal_model(g, case.structure.cutoff, case.structure.damping_ratio, rigid_ratio=0.02)
    outside = np.setdiff1d(np.arange(n), a_nodes)
    assert np.abs(mm.vertex_shapes[outside]).max() == 0.0
    k = min(20, mm.n_normal)
    up = mm.normal_frequencies_hz[:k] / ref.normal_frequencies_hz[:k] - 1
    print(f"\na-set {len(a_nodes)} of {n} nodes: imported K, M vs the reduced ones {e:.1e}; "
          f"Guyan / full "
          f"frequency - 1 in [{up.min():.1e}, {up.max():.1e}] (first {k} modes)")
    assert e < 1e-14
    assert up.min() > -1e-9 and up.max() < 0.05          # measured 1.5e-5 .. 2.2e-2


def test_nastran_written_op4_reads_correctly():
    # pyyeti's wheel ships OUTPUT4 files written by NX Nastran 9 (tests/nas2cam_csuper): the
    # Craig-Bampton KXX of the inboard model holds the fixed-interface eigenvalues on its q-set
    # diagonal (modal mass 1), which Nastran also printed in inboard.out (7 digits).
    from plfsep_mb.physics.structure.nastran import check_square_symmetric, read_matrices
    d = Path(pyyeti.__file__).parent / "tests" / "nas2cam_csuper"
    if not (d / "inboard.op4").is_file():
        pytest.skip("this pyyeti wheel has no Nastran-written test data")
    K, M, labels, names = read_matrices(d / "inboard.op4", "KXX", "MXX")
    assert K.shape == M.shape == (32, 32) and labels is None and names == ("KXX", "MXX")
    check_square_symmetric(K, d, "KXX")
    check_square_symmetric(M, d, "MXX")
    lam = K.diagonal()[24:]
    text = (d / "inboard.out").read_text(errors="replace")
    tables = []
    for block in text.split("R E A L   E I G E N V A L U E S")[1:3]:
        rows = [ln.split() for ln in block.splitlines()[1:12]]
        tables.append([float(r[2]) for r in rows if len(r) == 7 and r[0].isdigit()])
    printed = tables[0][:3] + tables[1][:1]       # fixed-interface modes, then the next table
    print("\nNastran printed eigenvalues", printed, "\nKXX q-set diagonal", lam[:4])
    assert np.allclose(lam[:4], printed, rtol=1e-6)      # printed with 7 digits
    assert np.allclose(M.diagonal()[24:], 1.0, rtol=1e-6)


def test_uset_eqexin_of_nastran_written_op2_map_the_aset_rows(tmp_path):
    # pyyeti's wheel ships OUTPUT2 files written by NASTRAN: (a) nas2cam_notall6_msc2017 (MSC
    # 2017, a Craig-Bampton a-set of 29 DOFs, some GRIDs with fewer than six): the a-set rows
    # read from its USET/EQEXIN tables pick, out of NASTRAN's own g-set shapes PHG, exactly
    # its a-set shapes PHA (same file pair); (b) inboard.op2 (PARAM,POST,-1): the g-set rows
    # are the GRIDs of inboard.dat, six components each, then the SPOINTs (component 0).
    from plfsep_mb.physics.structure.nastran import (NastranError, load_nastran,
                                                     read_uset_dofs)
    d = Path(pyyeti.__file__).parent / "tests" / "nas2cam_extseout"
    if not (d / "nas2cam_notall6_msc2017.op2").is_file():
        pytest.skip("this pyyeti wheel has no Nastran-written OUTPUT2 data")
    mats = op4.read(str(d / "nas2cam_notall6_msc2017.op4"))
    a_rows = read_uset_dofs(d / "nas2cam_notall6_msc2017.op2", 29, "KAA")
    g_rows = read_uset_dofs(d / "nas2cam_notall6_msc2017.op2", 34, "PHG")
    where = {tuple(r): i for i, r in enumerate(g_rows)}
    pick = [where[tuple(r)] for r in a_rows]
    assert len(set(pick)) == 29 and np.array_equal(mats["phg"][pick], mats["pha"])
    assert np.array_equal(a_rows[:3], [[373, 1], [373, 2], [373, 3]])
    grids = bulk.rdgrids(str(d / "inboard.dat"))[:, 0].astype(int)
    rows = read_uset_dofs(d / "inboard.op2", 164, "KGG")
    assert np.array_equal(rows[:6 * len(grids)], np.column_stack(
        [np.repeat(grids, 6), np.tile(np.arange(1, 7), len(grids))]))
    assert np.all(rows[6 * len(grids):, 1] == 0)
    # the a-set's SPOINTs (modal DOFs) are refused with the file named; a size mismatch too
    with pytest.raises(NastranError, match="scalar points"):
        load_nastran(_spec_in(d, uset="nas2cam_notall6_msc2017.op2",
                              matrices="nas2cam_notall6_msc2017.op4", bulk="inboard.dat"))
    with pytest.raises(NastranError, match="29 a-set and 34 g-set DOFs; KAA has 30 rows"):
        read_uset_dofs(d / "nas2cam_notall6_msc2017.op2", 30, "KAA")


def _spec_in(folder, **paths):
    """A NastranSpec of files in ``folder`` (SI, no frame change)."""
    import dataclasses
    from plfsep_mb.physics.structure.nastran import NastranSpec
    blank = {f.name: None for f in dataclasses.fields(NastranSpec)}
    blank.update(stiffness="", mass="", length_m=1.0, force_n=1.0, time_s=1.0, wtmass=1.0,
                 joint_tolerance_m=1e-3, axis="z", station_datum_m=0.0, clocking_rad=0.0,
                 span=(0.0, 2 * math.pi / 3))
    return NastranSpec(**{**blank, **{k: Path(folder) / v for k, v in paths.items()}})


def test_mass_and_cg_mismatch_is_a_named_warning_printed_once(tmp_path, monkeypatch, capsys, case,
                                                              fe, ref):
    # Issue 16 check "mass and c.g. against the case geometry (warn beyond a stated
    # tolerance)": the sector with M x 1.2 -> ModelGeometryWarning naming the file, the mass
    # difference (1.2 x the plain one's, to 1e-12) and the 5 % limit, on every load (built
    # and cached); the plain model -> none; `plfsep modes` prints it once as a 'warning:' line.
    import warnings
    from plfsep_mb.physics.structure.build import ModelGeometryWarning, geometry_check
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path / "cache"))
    write_bulk(tmp_path / "sector.bdf", fe.coords, fe.quads)
    op4.write(str(tmp_path / "heavy.op4"), {"KAA": fe.K, "MAA": 1.2 * fe.M})
    heavy = sector_case(tmp_path, 'matrices = "heavy.op4"\nbulk = "sector.bdf"\n', "heavy")
    plain = geometry_check(case, ref)
    assert plain["warning"] is None
    d0 = plain["mass_rel_diff"]
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        for _ in range(2):                                  # built, then cached
            mm, hit = modal_model_and_hit(heavy)
    ours = [w for w in got if issubclass(w.category, ModelGeometryWarning)]
    assert len(ours) == 2 and hit and "heavy.op4" in str(ours[0].message)
    dm = mm.info["geometry_check"]["mass_rel_diff"]
    assert abs((1 + dm) / (1 + d0) - 1.2) < 1e-12 and f"{dm:+.1%}" in str(ours[0].message)
    assert "beyond 5%" in str(ours[0].message)
    code, err = _exit_code(monkeypatch, capsys, ["modes", str(tmp_path / "heavy.toml"),
                                                 "--out", str(tmp_path / "o")])
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code in (0, None) and len(lines) == 1 and lines[0].startswith("warning: ")
    assert "heavy.op4" in lines[0]


def _exit_code(monkeypatch, capsys, argv):
    import sys
    from plfsep_mb.cli import main
    monkeypatch.setattr(sys, "argv", ["plfsep", *argv])
    with pytest.raises(SystemExit) as ex:
        main()
    return ex.value.code, capsys.readouterr().err


def test_bad_files_exit_2_with_one_line(tmp_path, monkeypatch, capsys, fe):
    # Issue 16: a truncated record, a non-symmetric K, a missing GRID, a seventh zero-energy
    # mode -> `plfsep modes` exits 2 with one line naming the file and what is wrong (the
    # zero-energy modes counted by the Sturm sequence below rigid_tolerance f_1).
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path / "cache"))
    write_bulk(tmp_path / "sector.bdf", fe.coords, fe.quads)
    write_bulk(tmp_path / "short.bdf", fe.coords[:-1], fe.quads, faces=False)
    op4.write(str(tmp_path / "good.op4"), {"KAA": fe.K, "MAA": fe.M}, binary=True, sparse="bigmat")
    raw = (tmp_path / "good.op4").read_bytes()
    (tmp_path / "trunc.op4").write_bytes(raw[: len(raw) // 2])
    Kn = fe.K.tolil()
    Kn[0, 1] += 1e-3 * abs(fe.K).max()
    op4.write(str(tmp_path / "nonsym.op4"), {"KAA": Kn.tocsr(), "MAA": fe.M})
    # a mechanism: an extra GRID (a 1 kg mass at a joint node) tied by springs in five
    # components and free to spin in the sixth -> exactly 7 zero-energy modes
    p, N = int(fe.joint_nodes[0][3]), fe.K.shape[0]
    a, b = np.arange(6 * p, 6 * p + 5), N + np.arange(5)
    ks = 1e9 * np.ones(10)
    tie = sp.coo_matrix((np.r_[ks, -ks], (np.r_[a, b, a, b], np.r_[a, b, b, a])),
                        shape=(N + 6, N + 6))
    op4.write(str(tmp_path / "mech.op4"),
              {"KAA": sp.block_diag([fe.K, sp.csr_matrix((6, 6))]) + tie,
               "MAA": sp.block_diag([fe.M, sp.diags([1.0, 1.0, 1.0, 1e-2, 1e-2, 1e-2])])})
    write_bulk(tmp_path / "mech.bdf", np.vstack([fe.coords, fe.coords[p]]), fe.quads)
    n = len(fe.coords)
    (tmp_path / "dofs.txt").write_text("".join(f"{GID0 + i} {c}\n" for i in range(n)
                                               for c in range(1, 7)))
    cases = {"trunc": ("trunc.op4", "sector.bdf", "unreadable OUTPUT4"),
             "nonsym": ("nonsym.op4", "sector.bdf", "matrix KAA: expected symmetric"),
             "nogrid": ("good.op4", "short.bdf", f"no GRID card for GRID {GID0 + len(fe.coords) - 1}"),
             "mech": ("mech.op4", "mech.bdf", "found 7 below")}
    for name, (mat, blk, what) in cases.items():
        extra = 'dofs = "dofs.txt"\n' if name == "nogrid" else ""
        sector_case(tmp_path, f'matrices = "{mat}"\nbulk = "{blk}"\n' + extra, name)
        code, err = _exit_code(monkeypatch, capsys, ["modes", str(tmp_path / f"{name}.toml"),
                                                     "--out", str(tmp_path / "out")])
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1, (name, err)
        assert what in lines[0] and (mat in lines[0] or blk in lines[0]), (name, lines[0])
        print(f"\n{name}: {lines[0]}")
    # the good model: `plfsep modes --export` writes the reduced model, which pyyeti reads
    sector_case(tmp_path, 'matrices = "good.op4"\nbulk = "sector.bdf"\n', "good")
    from typer.testing import CliRunner
    from plfsep_mb.cli import app
    r = CliRunner().invoke(app, ["modes", str(tmp_path / "good.toml"), "--out", str(tmp_path / "o"),
                                 "--export", str(tmp_path / "x")])
    assert r.exit_code == 0, r.output
    said = " ".join(r.output.split())                       # rich wraps at 120 columns
    assert "imported" in said and "massless DOFs condensed" in said
    d = op4.read(str(tmp_path / "x" / "reduced.op4"))
    z = np.load(tmp_path / "x" / "reduced.npz")
    w2 = d["omega2"].ravel()
    # Eq 12 again from the exported matrices: K_r Phi = M_r Phi Omega^2 (measured 1e-15)
    import scipy.linalg as sla
    lam = sla.eigh(d["kred"], d["mred"], eigvals_only=True)
    assert np.allclose(lam, w2, rtol=1e-9) and np.array_equal(z["OMEGA2"].ravel(), w2)
    assert np.allclose(d["tvert"] @ d["phired"], d["psivert"], atol=1e-9 * np.abs(d["psivert"]).max())
    assert d["jntmap"].shape == (sum(len(j) for j in fe.joint_nodes), 4)


@pytest.mark.slow
def test_op4_import_gives_the_same_titan4_push_phase(tmp_path, monkeypatch, fe):
    # Issue 16: the built-in (coarse) sector through OUTPUT4 + bulk data gives the same
    # titan4-flight push-phase result (sector rates) to 1e-6 (measured: see the print).
    from plfsep_mb.run.simulate import build_coupled, run_push, sector_rates
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path / "cache"))
    write_bulk(tmp_path / "sector.bdf", fe.coords, fe.quads)
    op4.write(str(tmp_path / "s.op4"), {"KAA": fe.K, "MAA": fe.M}, binary=True, sparse="bigmat")
    c_nas = sector_case(tmp_path, 'matrices = "s.op4"\nbulk = "sector.bdf"\n' + _joints_toml(fe))
    c_ref = load_case("titan4-flight", overrides=COARSE)
    out = []
    for c in (c_ref, c_nas):
        mm, _ = modal_model_and_hit(c)
        cm = build_coupled(c, modal=mm)
        st, _, info = run_push(cm)
        r = sector_rates(cm, st.q, st.v, st.t)
        out.append(np.r_[st.t, r["velocity"].ravel(), r["omega"].ravel()])
    err = np.abs(out[1] - out[0]).max() / np.abs(out[0]).max()
    print(f"\npush phase to t = {out[0][0] * 1e3:.3f} ms: sector velocities and rates agree to "
          f"{err:.1e} of the largest")
    assert err < 1e-6
