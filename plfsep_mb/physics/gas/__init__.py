"""Charge ignition and the joint gas network (DESIGN 2.2-2.3, paper Eqs 1-7 and 16-24).

Kernels (plain NumPy, SI, no I/O): `charge` (Eqs 1-7), `orifice` (Eqs 16-18), `network`
(GasNetwork model + GasState + step). `params` builds them from a Case; `run` is the
`plfsep gas` job.
"""
