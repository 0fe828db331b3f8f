"""The compiled link flows of the gas network (`core.gas._rates`, paper Eqs 16-19) against the orifice law of
`physics.gas.orifice` (Anderson, Modern Compressible Flow, Eqs 5.21, 5.38) link by link, on a random network
whose links take every branch: closed, equal pressures, choked, unchoked and limiter-bound."""
import numpy as np

from plfsep_mb.core import gas as G
from plfsep_mb.core import heat as H
from plfsep_mb.physics.gas.orifice import choked_flow_function, critical_pressure_ratio, flow_function

R, CV = 235.0, 1308.0
GAMMA = 1.0 + R / CV


def _par(p_amb, T_amb):
    par = np.zeros(G.HEAT0 + H.N_HP)
    par[G.R_], par[G.CV], par[G.GAMMA], par[G.C_E] = R, CV, GAMMA, CV + R
    par[G.P_AMB], par[G.T_AMB] = p_amb, T_amb
    par[G.PR_CRIT], par[G.PSI_CRIT] = critical_pressure_ratio(GAMMA), choked_flow_function(GAMMA)
    return par


def _reference(p, T, a, b, cda, lim, pr_crit):
    """Signed mdot (kg/s), the flow before the limiter (chord bound where the limiter binds below it) and
    the branch of every link, from the orifice law in numpy."""
    dp = p[a] - p[b]
    up = np.where(dp >= 0.0, a, b)
    hi, lo = np.maximum(p[a], p[b]), np.minimum(p[a], p[b])
    pr = lo / hi
    psi = flow_function(pr, GAMMA)
    m_or = cda * hi / np.sqrt(R * T[up])
    mlim = np.abs(dp) * lim / (R * T[up])
    k = 2.0 * GAMMA / (GAMMA - 1.0)
    chord = np.sqrt(k * (pr_crit ** (1 / GAMMA) - pr_crit) / (1.0 - pr_crit) * pr * (1.0 - pr))
    shut = (cda == 0.0) | (dp == 0.0)
    choked = ~shut & (pr < pr_crit)
    bound = ~shut & ~choked & (mlim <= m_or * chord)
    mdot = np.where(shut, 0.0, np.sign(dp) * np.minimum(m_or * psi, mlim))
    flow = np.where(shut, 0.0, np.sign(dp) * m_or * np.where(bound, chord, psi))
    return mdot, flow, T[up], {"shut": shut, "choked": choked, "bound": bound, "unchoked": ~(shut | choked | bound)}


def test_link_flows_match_the_orifice_law_on_every_branch():
    rng = np.random.default_rng(7)
    N, L = 60, 400
    T = rng.uniform(300.0, 3000.0, N)
    p = 1e5 * np.exp(rng.uniform(0.0, 4.0, N))
    V = rng.uniform(1e-5, 1e-4, N)
    p[1], V[1] = p[0], V[0]                       # a pair at equal pressures
    U = p * V / (GAMMA - 1.0)
    m = U / (CV * T)
    par = _par(1e5, 294.0)
    wk, lw = G.new_work_arrays(N, L)
    wk[G.WVINV, :N] = 1.0 / V
    a = rng.integers(0, N, L)
    b = rng.integers(0, N + 1, L)                # N: the ambient
    b = np.where(b == a, N, b)
    a[:5], b[:5] = 0, 1
    link_ab = np.stack([a, b]).astype(np.uint32)   # as physics.gas.network packs it
    cda = rng.uniform(1e-7, 1e-5, L)
    cda[rng.random(L) < 0.1] = 0.0               # closed links
    lim = cda * np.exp(rng.uniform(-3.0, 3.0, L)) * 1e3   # the limiter binds on some links, not on others
    lw[G.LCDA], lw[G.LLIM] = cda, lim
    dm, dU = wk[G.WDM], wk[G.WDU]
    G._rates(par, link_ab, m, U, wk, lw, dm, dU)

    p_all, T_all = wk[G.WP], wk[G.WT]            # the subcell state the rates saw (p = (g - 1) U / V)
    assert np.allclose(p_all, np.append(p, 1e5), rtol=1e-15) and np.allclose(T_all, np.append(T, 294.0), rtol=1e-15)
    mdot, flow, T_up, branch = _reference(p_all, T_all, a, b, cda, lim, par[G.PR_CRIT])
    assert min(int(v.sum()) for v in branch.values()) >= 20, {k: int(v.sum()) for k, v in branch.items()}
    ref_dm, ref_dU = np.zeros(N + 1), np.zeros(N + 1)
    e = mdot * T_up * (CV + R)
    np.add.at(ref_dm, a, -mdot)
    np.add.at(ref_dm, b, mdot)
    np.add.at(ref_dU, a, -e)
    np.add.at(ref_dU, b, e)
    # closed links and equal pressures give exactly no flow
    assert np.all(lw[G.LFLOW][branch["shut"]] == 0.0)
    scale = np.abs(flow).max()
    # achieved 4.2e-16 (flow), 1.7e-16 (dm), 1.5e-16 (dU) relative to the largest entry
    assert np.abs(lw[G.LFLOW] - flow).max() <= 4e-15 * scale
    assert np.abs(dm - ref_dm).max() <= 2e-15 * np.abs(ref_dm).max()
    assert np.abs(dU - ref_dU).max() <= 2e-15 * np.abs(ref_dU).max()
