"""The multi-axial RTHS benchmark (maRTHS; Condori Uribe et al., Front. Built
Environ. 9:1270996, 2023): its models, numbers and kernels, and a run of it.

One job per module (docs/marths.md has the numbers each one is tested to):

* ``frame`` -- the physical substructure, a one-storey one-bay steel frame,
  condensed to the loaded node's (X, theta), and its restoring force;
* ``geometry`` -- the coupler: the two actuators' strokes <-> (X, theta),
  and actuator forces -> the X force and theta moment;
* ``plant`` -- the 2 x 2 control plant, commands -> measured strokes, with
  its uncertain draws, noise, quantisation and the volts of the commands;
* ``newmark`` -- the Newmark average-acceleration step both structures use;
* ``substructure`` -- the 29-DOF numerical substructure (the reference frame
  minus the physical frame's partition);
* ``reference`` -- the reference structure, the whole frame, run beside a test;
* ``criteria`` -- the benchmark's evaluation criteria J1-J10, the
  synchronisation figures and its "realizable" verdict;
* ``coupled`` -- the coupled EADC: one EKF of both actuators' lags and the
  2 x 2 gain matrix, K_hat^-1 then eq. (19) per actuator;
* ``rls_fir`` -- RoDeAC's baseline: a 4-tap FIR inverse per actuator adapted
  by RLS, and its offline calibration;
* ``trial`` -- one trial of the closed loop in fast mode (Python, not a
  run) with any of those compensators, and the calibration's trials.
* ``alpha`` -- each actuator's eq. (19) alpha for the EADCs, chosen offline
  on calibration trials;
* ``serving`` -- the plant served over OpenFresco's generic TCP protocol with
  two actuators (``eadc rig-emulator --marths``);
* ``remote`` -- the client side: the plant behind such a server, for ``trial``;
* ``run`` -- the benchmark as a run of the engine (``rig.kind = marths``):
  the rig, the parts and the step inside ``engine.run``.

The data (the reference frame's K and M from SAP2000) come from
FermandoisLab/maRTHS-bmk-RoDeAC (MIT licence, engine/data/marths-LICENSE.txt).
Only ``trial``, ``coupled``, ``criteria``, ``serving`` and ``remote`` import
other parts of the engine (the estimator, the compensator, their configs,
the record reader, the peak error of engine.metrics, the OpenFresco
protocol), and ``run`` the loop, the safety rules and the telemetry; the
engine imports this package only where the benchmark is asked for (a run
of ``rig.kind = marths``, the emulator's ``--marths`` sessions), never at
its own import (scipy's plant).
"""
