"""
Headless core of formation_keeper: numpy/scipy only, never rclpy or message types.

Modules follow the concepts of Cao and Morse (ECC 2007): ``geometry`` (error model, eq. 13 and
17), ``parameter_set`` (the set of candidate matrices), ``estimator`` (eqs. 25-26),
``controller`` (eq. 27), ``monitor`` (eqs. 28-29), ``switching`` (dwell-time logic),
``supervisor`` (their composition), ``gate``, ``noise``, ``scenario``, ``simulate`` and
``metrics``.
"""
