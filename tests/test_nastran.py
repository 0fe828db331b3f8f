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

from plfsep_mb.inputs.case import CaseError, load_case  # noqa: E402
from plfsep_mb.physics.structure.build import (fe_params_from_case,  # noqa: E402
                                               modal_model_and_hit)
from plfsep_mb.physics.structure.fe import build_sector_fe  # noqa: E402
from plfsep_mb.physics.structure.modes import modal_model  # noqa: E402

COARSE = ("structure.elements_circumferential=8", "structure.elements_meridional=20")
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


def write_bulk(path, xyz, quads, cd=None, cords="", params="", faces=True):
    """GRID* (large field, 10 digits) and CQUAD4 cards of a node set (IDs GID0 + i)."""
    ids = GID0 + np.arange(len(xyz))
    with open(path, "w") as fh:
        fh.write("BEGIN BULK\n" + params + cords)
        bulk.wtgrids(fh, ids, xyz=xyz, cd=0 if cd is None else cd, form="{:16.9e}")
        if faces:
            for e, q in enumerate(quads):
                fh.write("CQUAD4,{},1,{},{},{},{}\n".format(e + 1, *(GID0 + np.asarray(q))))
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


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) / np.asarray(b) - 1.0)))


def test_op4_binary_ascii_and_dmig_round_trip_frequencies(tmp_path, monkeypatch, case, fe, ref):
    # Issue 16 "round trip": the built-in sector as OUTPUT4 (binary, ASCII, sparse BIGMAT and
    # dense) and as DMIG punch + GRID/CQUAD4 bulk -> the same final frequencies to 1e-8.
    # Measured: 1.1e-10 for all three (the GRID* coordinates carry 10 digits).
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
    assert max(errs.values()) < 1e-9


def test_ten_digit_dmig_punch_limits_agreement(tmp_path, case, fe, ref):
    # NASTRAN punches DMIG with 10 significant digits (pyyeti wtdmig likewise): K rounded at
    # 2e-10 of max|K| lifts the rigid modes to ~0.016 Hz (1e-2 f_1, inside the 0.02 default
    # rigid_tolerance) and moves the normal-mode frequencies by up to 2.6e-6 (measured) and
    # the attachment-dominated final ones by up to 7.6e-4: the precision is the file's, so
    # OUTPUT4 (16 digits or binary) is the recommended export (README).
    import pandas as pd
    from plfsep_mb.physics.structure.nastran import NastranSpec, load_nastran
    n = len(fe.coords)
    lab = pd.MultiIndex.from_arrays([np.repeat(GID0 + np.arange(n), 6), np.tile(np.arange(1, 7), n)])
    bulk.wtdmig(str(tmp_path / "p10.pch"), {"KAAX": pd.DataFrame(fe.K.toarray(), lab, lab),
                                            "MAAX": pd.DataFrame(fe.M.toarray(), lab, lab)})
    write_bulk(tmp_path / "sector.bdf", fe.coords, fe.quads)
    g = load_nastran(NastranSpec(matrices=tmp_path / "p10.pch", bulk=tmp_path / "sector.bdf"))
    mm = modal_model(g, case.structure.cutoff, case.structure.damping_ratio, rigid_ratio=0.02)
    e_n = rel(mm.normal_frequencies_hz, ref.normal_frequencies_hz)
    e_f = rel(mm.omega, ref.omega)
    print(f"\n10-digit DMIG: normal modes {e_n:.1e}, final modes {e_f:.1e}")
    assert e_n < 3e-5 and e_f < 8e-3
