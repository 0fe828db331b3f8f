"""Benchmark (not a test, issue 13): one sector's rigid + modal integration, ours against Exudyn, on the
same modal body and the same load history.

The coupled push phase of CASE (default titan4-flight) is stepped once with `run.simulate.push_step`
and sector S1's loads are recorded per step: the world force F (N) and the world moment M about the
c.g. (N m), and the modal forces f (N m^0.5 kg^0.5, mass-normalised modes), all held over the step
[t_n, t_n + dt] (zero-order hold). That history then drives, for the same steps of dt:

* ours: a one-free-flyer Pinocchio model, `pin.aba` + `core.push.rigid_increment` (semi-implicit
  Euler, c.g. velocity in world axes) + `pin.integrate`, and the modes by `core.modal.modal_step`
  (the exact recurrence of damped oscillators for piecewise-constant forces), as `push_step` does;
* Exudyn: NodeRigidBodyEP / NodeRigidBodyRotVecLG + ObjectRigidBody (same mass, inertia about the
  c.g.), LoadForceVector + LoadTorqueVector (world axes, at the c.g.) and LoadMassProportional
  (gravity), the modes as NodeGenericODE2 + ObjectGenericODE2 (M = I, K = diag w^2,
  D = diag 2 zeta w, sparse), with two fixed-step solvers: the implicit trapezoidal rule
  (Newmark beta = 1/4, gamma = 1/2, index-2 Euler-parameter constraint, modified Newton) and the
  explicit Lie-group RK44. The loads are set once per step by a Python PreStepUserFunction (Exudyn's
  symbolic user functions cannot index a table by time, so a Python callback is unavoidable); each
  solver is also timed with constant loads and no callback, to separate the callback cost.

Printed: wall times for the same steps and their ratio to ours, and the agreement of the response
(c.g. position, velocity and angular velocity in world axes, modal coordinates and velocities) at
the end of the history and the maximum over time.

    pip install -e ".[bench]"
    PLFSEP_CACHE=/path/to/cache python benchmarks/bench_exudyn.py [CASE]
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import exudyn as exu
import numpy as np
import pinocchio as pin
from exudyn.itemInterface import (LoadForceVector, LoadMassProportional, LoadTorqueVector, MarkerBodyMass,
                                  MarkerBodyRigid, NodeGenericODE2, NodeRigidBodyEP, NodeRigidBodyRotVecLG,
                                  ObjectGenericODE2, ObjectRigidBody, SensorNode)

from plfsep_mb.core.modal import modal_step
from plfsep_mb.core.push import rigid_increment
from plfsep_mb.core.rotation import poses
from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.multibody.flexible import modal_recurrence, recurrence_coefficients
from plfsep_mb.physics.multibody.model import build_sector_model, initial_configuration
from plfsep_mb.run import simulate as S

REPEATS = 3   # wall time: best of, the machine may be shared
SOLVERS = {"trapezoidal": "implicit trapezoidal (Newmark 1/4, 1/2), Euler parameters, index 2",
           "rk44": "explicit RK44, Lie-group rotation vector"}


@dataclass
class Response:
    """Sector response at t_0 .. t_N (rows): c.g. position p, velocity v and angular velocity w (world
    axes; m, m/s, rad/s), modal coordinates Q and velocities V."""

    p: np.ndarray
    v: np.ndarray
    w: np.ndarray
    Q: np.ndarray
    V: np.ndarray

    @classmethod
    def zeros(cls, n_steps: int, m: int) -> Response:
        z3 = lambda: np.zeros((n_steps + 1, 3))   # noqa: E731
        return cls(z3(), z3(), z3(), np.zeros((n_steps + 1, m)), np.zeros((n_steps + 1, m)))


@dataclass
class History:
    """Sector S1's loads per step (F, M world about the c.g.; f modal), its body and the coupled response."""

    F: np.ndarray
    M: np.ndarray
    f: np.ndarray
    mass: float
    inertia: np.ndarray      # about the c.g., world axes at t = 0 (= body axes)
    cg0: np.ndarray
    gravity: np.ndarray
    omega: np.ndarray
    zeta: np.ndarray
    dt: float
    coupled: Response

    @property
    def n_steps(self) -> int:
        return self.F.shape[0]


def record(case_name: str) -> History:
    """Step the whole coupled push phase and keep sector 0's loads and response."""
    cm = S.build_coupled(load_case(case_name))
    st, data, w = S.initial_push_state(cm), cm.pin_model.createData(), S._Work(cm)
    F, M, f, q, v, Q, V = [], [], [], [st.q[:7].copy()], [st.v[:6].copy()], [], []
    m = cm.rec_push.omega.size // 3
    Q.append(st.Q.reshape(3, m)[0].copy())
    V.append(st.V.reshape(3, m)[0].copy())
    while not S.push_finished(cm, st):
        S.push_step(cm, data, st, w)
        F.append(w.F[0].copy())
        M.append(w.M[0].copy())
        f.append(w.f_modal[0].copy())
        q.append(st.q[:7].copy())
        v.append(st.v[:6].copy())
        Q.append(st.Q.reshape(3, m)[0].copy())
        V.append(st.V.reshape(3, m)[0].copy())
    q, v = np.array(q), np.array(v)
    p, R = np.empty((len(q), 3)), np.empty((len(q), 3, 3))
    poses(np.ascontiguousarray(q.ravel()), p, R)
    coupled = Response(p, np.einsum("nij,nj->ni", R, v[:, :3]), np.einsum("nij,nj->ni", R, v[:, 3:]),
                       np.array(Q), np.array(V))
    return History(np.array(F), np.array(M), np.array(f), float(cm.masses[0]), cm.inertia_world[0].copy(),
                   cm.cg0[0].copy(), cm.gravity.copy(), cm.rec_push.omega.reshape(3, m)[0].copy(),
                   cm.rec_push.zeta.reshape(3, m)[0].copy(), float(cm.dt), coupled)


def run_ours(h: History) -> tuple[Response, float]:
    """Our rigid + modal step on the history, as `push_step` does for one sector; (response, wall s)."""
    model = build_sector_model(np.array([h.mass]), h.cg0[None], h.inertia[None], h.gravity, names=("S1",))
    data = model.createData()
    coef = recurrence_coefficients(modal_recurrence(h.omega, h.zeta, h.dt))
    n, m = h.n_steps, h.omega.size
    out = Response.zeros(n, m)
    q, v = initial_configuration(model, h.cg0[None]), np.zeros(6)
    Q, V = np.zeros(m), np.zeros(m)
    p, R = np.zeros((1, 3)), np.zeros((1, 3, 3))
    v_w, w, dq, tau = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(6), np.zeros(6)
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    f1 = fext[1]
    F, M, f, dt = h.F, h.M, h.f, h.dt
    poses(q, p, R)
    out.p[0] = p[0]
    t0 = time.perf_counter()
    for k in range(n):
        Rk = R[0]
        f1.linear = Rk.T @ F[k]
        f1.angular = Rk.T @ M[k]
        a = pin.aba(model, data, q, v, tau, fext)
        rigid_increment(R, v, a, dt, v_w, w, dq)
        q = pin.integrate(model, q, dq)
        poses(q, p, R)
        v[:3] = R[0].T @ v_w[0]
        v[3:] = w[0]
        modal_step(coef, Q, V, f[k], f[k], Q, V)
        out.p[k + 1], out.v[k + 1], out.w[k + 1] = p[0], v_w[0], R[0] @ w[0]
        out.Q[k + 1], out.V[k + 1] = Q, V
    return out, time.perf_counter() - t0


def _diagonal(values: np.ndarray) -> exu.MatrixContainer:
    """Sparse diagonal matrix container."""
    i = np.arange(values.size, dtype=float)
    c = exu.MatrixContainer()
    c.SetWithSparseMatrixCSR(values.size, values.size, np.column_stack([i, i, values]).tolist(), useDenseMatrix=False)
    return c


def run_exudyn(h: History, solver: str, history: bool = True) -> tuple[Response, float, float]:
    """The same body and loads in Exudyn; (response, wall s of SolveDynamic, Newton iterations per step).

    history False: the loads stay at their first value and no callback is set (timing only).
    trapezoidal: it uses the loads at both ends of a step, so the load at t_k is the mean of the held
    values either side (f_n-1 + f_n) / 2, which centres each step's impulse on f_n; rk44: every stage
    of step n sees f_n.
    """
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    trap = solver == "trapezoidal"
    n, m, dt = h.n_steps, h.omega.size, h.dt
    if trap:
        node = NodeRigidBodyEP(referenceCoordinates=list(h.cg0) + [1.0, 0.0, 0.0, 0.0])
        mid = lambda a: np.vstack([a[:1], 0.5 * (a[1:] + a[:-1]), a[-1:]])   # noqa: E731  loads at t_0 .. t_N
        F, M, f, lag = mid(h.F), mid(h.M), mid(h.f), 0
    else:
        node = NodeRigidBodyRotVecLG(referenceCoordinates=list(h.cg0) + [0.0, 0.0, 0.0])
        F, M, f, lag = h.F, h.M, h.f, 1
    I = h.inertia
    n_rigid = mbs.AddNode(node)
    body = mbs.AddObject(ObjectRigidBody(mass=h.mass, inertia=[I[0, 0], I[1, 1], I[2, 2], I[1, 2], I[0, 2], I[0, 1]],
                                         nodeNumber=n_rigid))
    marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body))
    mbs.AddLoad(LoadMassProportional(markerNumber=mbs.AddMarker(MarkerBodyMass(bodyNumber=body)),
                                     loadVector=list(h.gravity)))
    load_F = mbs.AddLoad(LoadForceVector(markerNumber=marker, loadVector=list(F[0]), bodyFixed=False))
    load_M = mbs.AddLoad(LoadTorqueVector(markerNumber=marker, loadVector=list(M[0]), bodyFixed=False))
    n_modal = mbs.AddNode(NodeGenericODE2(numberOfODE2Coordinates=m, referenceCoordinates=[0.0] * m,
                                          initialCoordinates=[0.0] * m, initialCoordinates_t=[0.0] * m))
    modes = mbs.AddObject(ObjectGenericODE2(nodeNumbers=[n_modal], massMatrix=_diagonal(np.ones(m)),
                                            stiffnessMatrix=_diagonal(h.omega ** 2),
                                            dampingMatrix=_diagonal(2.0 * h.zeta * h.omega), forceVector=list(f[0])))
    if history:
        last = F.shape[0] - 1

        def pre_step(mbs, t):
            """Loads of the step ending at t."""
            k = min(round(t / dt) - lag, last)
            mbs.SetLoadParameter(load_F, "loadVector", F[k])
            mbs.SetLoadParameter(load_M, "loadVector", M[k])
            mbs.SetObjectParameter(modes, "forceVector", f[k])
            return True

        mbs.SetPreStepUserFunction(pre_step)
    ovt = exu.OutputVariableType
    sensors = [mbs.AddSensor(SensorNode(nodeNumber=nd, outputVariableType=var, storeInternal=True, writeToFile=False))
               for nd, var in ((n_rigid, ovt.Position), (n_rigid, ovt.Velocity), (n_rigid, ovt.AngularVelocity),
                               (n_modal, ovt.Coordinates), (n_modal, ovt.Coordinates_t))]
    mbs.Assemble()
    s = exu.SimulationSettings()
    s.timeIntegration.numberOfSteps = n
    s.timeIntegration.endTime = n * dt
    s.timeIntegration.verboseMode = 0
    s.show.statistics = False
    s.show.computationTime = False
    s.solution.file.write = False
    s.solution.sensors.writePeriod = dt
    s.linearSolver.solverType = exu.LinearSolverType.EigenSparse
    if trap:
        ga = s.timeIntegration.generalizedAlpha
        ga.useNewmark, ga.useIndex2Constraints, ga.spectralRadius = True, True, 1.0
        ga.newmarkBeta, ga.newmarkGamma = 0.25, 0.5
        s.timeIntegration.newton.useModifiedNewton = True
        solver_type = exu.DynamicSolverType.TrapezoidalIndex2
    else:
        s.timeIntegration.explicit.useLieGroupIntegration = True
        solver_type = exu.DynamicSolverType.RK44
    t0 = time.perf_counter()
    ok = mbs.SolveDynamic(s, solverType=solver_type)
    wall = time.perf_counter() - t0
    if not ok:
        raise RuntimeError(f"Exudyn {solver} failed")
    it = mbs.sys["dynamicSolver"].it
    newton = it.newtonStepsCount / n if trap else 0.0
    data = [mbs.GetSensorStoredData(k)[:, 1:] for k in sensors]
    if data[0].shape[0] != n + 1:
        raise RuntimeError(f"Exudyn {solver}: {data[0].shape[0]} sensor rows for {n} steps")
    return Response(*data), wall, newton


def best_of(fn, *args):
    """(result of the first call, best wall time over REPEATS calls); fn returns (result, wall, ...)."""
    runs = [fn(*args) for _ in range(REPEATS)]
    return runs[0], min(r[1] for r in runs)


def errors(ref: np.ndarray, other: np.ndarray, relative: bool = True) -> tuple[float, float]:
    """(|Δ| at t_N, max over t of |Δ|), divided by max over t of |ref| when relative."""
    d = np.linalg.norm(other - ref, axis=1)
    scale = np.linalg.norm(ref, axis=1).max() if relative else 1.0
    return d[-1] / scale, d.max() / scale


def main(argv: list[str]) -> None:
    case_name = argv[0] if argv else "titan4-flight"
    t0 = time.perf_counter()
    h = record(case_name)
    t_record = time.perf_counter() - t0
    n, m = h.n_steps, h.omega.size
    print(f"case {case_name}, sector S1: {n} steps of {h.dt * 1e6:.1f} us (push phase {n * h.dt * 1e3:.3f} ms), "
          f"{m} modes (max w dt = {h.omega.max() * h.dt:.3f}), mass {h.mass:.1f} kg; "
          f"history recorded in {t_record:.1f} s; exudyn {exu.__version__}")

    (ours, _), t_ours = best_of(run_ours, h)
    res, walls, newton = {}, {}, {}
    for solver in SOLVERS:
        (res[solver], _, newton[solver]), walls[solver] = best_of(run_exudyn, h, solver)
        _, walls[solver + " const"] = best_of(run_exudyn, h, solver, False)

    print(f"\nwall time for the same {n} steps (best of {REPEATS})        s   us/step   / ours")
    rows = [("ours: aba + semi-implicit Euler + exact modal recurrence", t_ours)]
    for solver, label in SOLVERS.items():
        extra = f", {newton[solver]:.2f} Newton it/step" if newton[solver] else ""
        rows += [(f"Exudyn {label}{extra}", None),
                 ("    load history (Python pre-step callback)", walls[solver]),
                 ("    constant loads, no callback", walls[solver + " const"])]
    for label, t in rows:
        print(f"  {label}" if t is None else f"  {label:56s} {t:6.3f} {t / n * 1e6:8.1f} {t / t_ours:8.2f}")

    print("\nagreement with ours: |Δ| at t_N and max over t, relative to max_t |ours| (position: m)")
    print(f"  {'':26s}" + "".join(f"{s + ' end':>17s}{s + ' max':>17s}" for s in ("coupled",) + tuple(SOLVERS)))
    quantities = [("c.g. velocity (world)", "v", True), ("angular velocity (world)", "w", True),
                  ("modal coordinates Q", "Q", True), ("modal velocities dQ/dt", "V", True),
                  ("c.g. position (m)", "p", False)]
    for label, key, rel in quantities:
        line = f"  {label:26s}"
        for other in (h.coupled, *res.values()):
            line += "".join(f"{e:17.2e}" for e in errors(getattr(ours, key), getattr(other, key), rel))
        print(line)
    disp = np.linalg.norm(ours.p - ours.p[0], axis=1).max()
    lead = 0.5 * h.dt * np.linalg.norm(ours.v[-1] - ours.v[0])
    print(f"  (c.g. displacement over the history {disp:.4f} m; 'coupled': the same sector inside push_step)")
    print("\nwhy they differ (integrator order):")
    print(f"  position: ours x_n+1 = x_n + dt v_n+1 (semi-implicit Euler, 1st order) leads by dt/2 |v_N - v_0| = "
          f"{lead:.2e} m")
    print("  velocities: a held world force (and a torque about a nearly fixed axis, as here) is integrated exactly\n"
          "    by ours and RK44 alike; the trapezoid sees the centred loads, exact again once the impulses are summed")
    print(f"  modes: ours exact for held forces; RK44 local error O((w dt)^5); trapezoid: period error (w dt)^2 / 12 "
          f"<= {(h.omega.max() * h.dt) ** 2 / 12:.1e} plus the centred loads")


if __name__ == "__main__":
    main(sys.argv[1:])
