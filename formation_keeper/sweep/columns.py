"""
The columns of the sweep table: what one row per (trial, controller) holds, in order.

The scenario parameters of the trial (its manoeuvre's and its base's among them), the metrics of
``simulate``, then what the sweep adds (the response to manoeuvres among them).
Names only: the code that fills the rows (:mod:`formation_keeper.sweep.trials`) and the code
that summarises and writes them (:mod:`formation_keeper.sweep.table`) share them without
importing each other.
"""

from __future__ import annotations

#: Columns of the scenario parameters in the table, before the metrics.
PARAMETER_COLUMNS = ('trial', 'controller', 'seed', 'heading_rad', 'noise_std_m',
                     'start_distance_m', 'start_bearing_rad', 'rate_hz', 'orientation_rad',
                     'shape', 'target', 'desired_distances', 'g_condition', 'duration_s_set',
                     'manoeuvre', 'path_segments', 'path_repeat', 'rotates', 'speed_mps',
                     'radius_m', 'turn_deg', 'period_s', 'stop_s', 'base', 'tag_x',
                     'base_lag_s', 'base_acceleration')
#: Text columns (everything else is a number, a boolean or empty).
TEXT_COLUMNS = ('controller', 'shape', 'target', 'desired_distances', 'manoeuvre',
                'path_segments', 'base', 'error')
#: The metrics keys of ``simulate`` (their order in the table).
METRIC_COLUMNS = ('converged', 'convergence_time_s', 'threshold_m', 'initial_range_error_m',
                  'peak_range_error_m', 'final_range_error_m', 'steady_rms_range_error_m',
                  'switches', 'gated_samples', 'duration_s', 'ghat_stayed_in_parameter_set')
#: Columns the sweep adds.
EXTRA_COLUMNS = ('success', 'first_reach_time_s', 'manoeuvres_counted', 'peak_after_manoeuvre_m',
                 'recovery_time_s', 'wall_time_s', 'error')
COLUMNS = PARAMETER_COLUMNS + METRIC_COLUMNS + EXTRA_COLUMNS
