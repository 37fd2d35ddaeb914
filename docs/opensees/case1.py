"""case1's base-isolated building in OpenSees, with the isolator tested on
eadc-lab's rig through a genericClient element (docs/opensees.md).

The building of the paper's Sect. 4: a base slab on the isolator and a
superstructure, isolated period 1 s with K_h,eq = 800 kN/m, fixed-base
period 0.4 s, 2 % damping, the base slab 20 % of the mass.  Node 1 is the
ground, node 2 the base slab, node 3 the superstructure; the isolator
(element 1) is the physical specimen, served by eadc-lab.

    # first: eadc-lab listens (here on its servo-hydraulic rig, as case1)
    eadc run --preset case1 --set substructure.kind=opensees --set substructure.tangent_stiffness=800e3
    # then, in another terminal:
    python docs/opensees/case1.py --record my-record.txt --port 8090

``--record``: two columns (t in s, ground acceleration in m/s^2), or one
column sampled at ``--record-dt``; none: a 2 Hz sine of 3 m/s^2 (a check of
the connection).  ``--steel01``: the superstructure's column as a Steel01
spring yielding at ``--yield-drift`` (a nonlinear superstructure).
``--out``: the base slab's absolute acceleration and displacement per
analysis step, as CSV.  Needs openseespy (``pip install openseespy``, and
Debian's libblas3 and liblapack3).
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np


def building(isolated_period=1.0, fixed_base_period=0.4, damping_ratio=0.02, isolator_stiffness=800e3,
             base_mass_fraction=0.2):
    """Masses (kg), the superstructure's spring (N/m) and dashpot (N s/m),
    as eadc-lab's built-in case1 sizes them (engine.substructure.base_isolated)."""
    m_total = isolator_stiffness * (isolated_period / (2 * math.pi)) ** 2
    m_b = base_mass_fraction * m_total
    m_s = m_total - m_b
    w_s = 2 * math.pi / fixed_base_period
    return m_b, m_s, m_s * w_s ** 2, 2 * damping_ratio * m_s * w_s


def read_record(path: str | None, record_dt: float | None, dt: float, duration: float) -> tuple[float, np.ndarray]:
    if path is None:
        t = np.arange(int(round(duration / dt)) + 2) * dt
        return dt, 3.0 * np.sin(2 * np.pi * 2.0 * t)
    data = np.loadtxt(path, delimiter="," if path.endswith(".csv") else None, ndmin=2)
    if data.shape[1] >= 2:
        return float(data[1, 0] - data[0, 0]), data[:, 1]
    if record_dt is None:
        sys.exit("a one-column record needs --record-dt")
    return record_dt, data[:, 0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1", help="where eadc-lab listens (substructure.host)")
    ap.add_argument("--port", type=int, default=8090, help="substructure.port")
    ap.add_argument("--dt", type=float, default=1e-4, help="the analysis step, s (substructure.analysis_dt)")
    ap.add_argument("--duration", type=float, default=10.0, help="s of analysis")
    ap.add_argument("--record", help="ground acceleration, m/s^2: two columns t, a; or one with --record-dt")
    ap.add_argument("--record-dt", type=float)
    ap.add_argument("--integrator", default="CentralDifference",
                    choices=["CentralDifference", "Newmark", "AlphaOS", "ExplicitDifference"])
    ap.add_argument("--algorithm", default="Linear", choices=["Linear", "Newton"],
                    help="Linear: one target per step (what a specimen needs); Newton is refused by eadc-lab "
                    "where it iterates")
    ap.add_argument("--steel01", action="store_true", help="a yielding (Steel01) superstructure")
    ap.add_argument("--yield-drift", type=float, default=0.01, help="--steel01: yield drift of the column, m")
    ap.add_argument("--out", help="CSV of t, the base slab's absolute acceleration and displacement")
    args = ap.parse_args()

    import openseespy.opensees as ops

    m_b, m_s, k_s, c_s = building()
    rec_dt, acc = read_record(args.record, args.record_dt, args.dt, args.duration)

    ops.wipe()
    ops.model("basic", "-ndm", 1, "-ndf", 1)
    ops.node(1, 0.0)
    ops.node(2, 0.0, "-mass", m_b)
    ops.node(3, 0.0, "-mass", m_s)
    ops.fix(1, 1)
    # the superstructure: a spring and a dashpot in one material (stress = k u + eta u')
    if args.steel01:
        ops.uniaxialMaterial("Steel01", 2, k_s * args.yield_drift, k_s, 0.02)
        ops.uniaxialMaterial("Viscous", 3, c_s, 1.0)
        ops.uniaxialMaterial("Parallel", 1, 2, 3)
    else:
        ops.uniaxialMaterial("Elastic", 1, k_s, c_s)
    ops.element("zeroLength", 2, 2, 3, "-mat", 1, "-dir", 1)
    # the isolator: eadc-lab moves the rig to each target and answers the force it measures
    ops.element("genericClient", 1, "-node", 1, 2, "-dof", 1, "-dof", 1, "-server", args.port, args.host)

    ops.timeSeries("Path", 1, "-dt", rec_dt, "-values", *acc.tolist())
    ops.pattern("UniformExcitation", 1, 1, "-accel", 1)
    ops.constraints("Plain")
    ops.numberer("Plain")
    ops.system("BandGeneral")
    # one target per step, as a physical specimen needs (docs/opensees.md)
    if args.integrator == "Newmark":
        ops.integrator("Newmark", 0.5, 0.25)
    elif args.integrator == "AlphaOS":
        ops.integrator("AlphaOS", 1.0)
    else:
        ops.integrator(args.integrator)
    if args.algorithm == "Newton":
        ops.test("NormDispIncr", 1e-12, 20)
    ops.algorithm(args.algorithm)
    ops.analysis("Transient")

    steps = int(round(args.duration / args.dt))
    rows = []
    t0 = time.perf_counter()
    for i in range(steps):
        if ops.analyze(1, args.dt) != 0:
            print(f"the analysis failed at step {i}", file=sys.stderr)
            break
        t = ops.getTime()
        ag = float(np.interp(t, np.arange(acc.size) * rec_dt, acc))
        rows.append((t, ops.nodeAccel(2, 1) + ag, ops.nodeDisp(2, 1)))
    wall = time.perf_counter() - t0
    ops.wipe()    # sends DIE: eadc-lab ends the run completed
    if args.out:
        np.savetxt(args.out, np.array(rows), delimiter=",", header="t_s,base_abs_acc_m_s2,base_disp_m")
    print(f"{len(rows)} analysis steps in {wall:.2f} s ({len(rows) / wall:.0f} steps/s); peak base acceleration "
          f"{max(abs(r[1]) for r in rows):.3f} m/s^2, peak isolator displacement "
          f"{1e3 * max(abs(r[2]) for r in rows):.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
