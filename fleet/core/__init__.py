"""Pure numeric core of fleet: no I/O, no clocks, no bus, no files.

Everything that decides how a vehicle moves lives here and is shared by the
in-process simulator, the distributed agents and the replay checker:

- :mod:`fleet.core.kinematics` -- unicycle model (1) and its exact step.
- :mod:`fleet.core.error_coordinates` -- tracking errors (3)/(14).
- :mod:`fleet.core.formation` -- setpoints from several leaders (10), and
  body-frame setpoints that move with their leaders.
- :mod:`fleet.core.laws` -- the tracking laws (the paper's (13)/(15), Kanayama's), each one
  formula on floats and arrays, with its certificate; a registry the config names them from.
- :mod:`fleet.core.control` -- the coupling of consensus FTC (15).
- :mod:`fleet.core.estimators` -- reference-velocity consensus estimators.
- :mod:`fleet.core.decision` -- the one decision pipeline (failsafe mode,
  errors, command, estimate) that the simulator and every vehicle run.
- :mod:`fleet.core.one_follower` -- its common case for one vehicle on
  floats (the same formulas, the same results, a tenth of the time).
- :mod:`fleet.core.limits` -- actuator limits: the commands' box and the plant's ramp.
- :mod:`fleet.core.plant` -- what moves the vehicles (the world's and the simulator's unicycles).
- :mod:`fleet.core.safety` -- the collision-avoidance filter (a CBF on
  look-ahead points).
- :mod:`fleet.core.links` -- the link fault model (drops, delays, blackouts).
- :mod:`fleet.core.graph` -- formation graph, validation, Laplacian.
- :mod:`fleet.core.certificate` -- the certificate's types (Theorem 4, corrected)
  and the persistence-of-excitation check (8).
- :mod:`fleet.core.reference` -- virtual reference vehicles.
- :mod:`fleet.core.names` -- the processes' names and the name patterns.

Edge-indexed arrays are the common currency: a quantity "per edge" has shape
``(E, ...)`` and ``follower`` (shape ``(E,)``, int) says which of the ``n``
followers each edge feeds. A single vehicle process calls the same functions
with its own incoming edges and ``n = 1``.
"""
