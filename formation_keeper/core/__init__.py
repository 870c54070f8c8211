"""
Headless core of formation_keeper: numpy/scipy only, never rclpy or message types.

Modules follow the concepts of Cao and Morse (ECC 2007), one concept each (docs/algorithm.md
Sec. 13): ``geometry`` (error model, eqs. 13 and 17), ``parameter_set`` (the set P of candidate
matrices) and ``design`` (P of a configuration), ``estimator`` (E, eqs. 25-26), ``controller``
(C, eq. 27), ``monitor`` (M, eqs. 28-29), ``switching`` (S), ``discretisation`` (E, C and the
integrator as one exact row system), ``schedule`` (gain schedules beside S), ``saturation``
(speed limit and guard), ``links`` (sample intake), ``drive`` (agent 0's base: from the tag's
velocity to a base command, Sec. 11), ``supervisor`` (their composition); the
leaves ``types``, ``errors`` and ``config``; and ``gate``, ``noise``, ``path`` (the formation's
path), ``scenario`` (the truth on it), ``body`` (agent 0's simulated base), ``simulate``,
``metrics``, ``inputlog``, ``linear``.
"""
