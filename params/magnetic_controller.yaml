# Flatness-based cascade controller (first paper, Section 2.2.2, Table 4). SI units.
# Tuning parameters (poles, observer, settle tolerances) are listed with their defaults in
# kickcatch_ros/magnetic/controller.py (CONTROLLER_SPECS); set any of them here.
magnetic_controller:
  ros__parameters:
    setup: setup1
    library_file: ""              # trajectory library (.npz, `kickcatch plan-library`); "" = plan each move
    planner_timeout_s: 120.0      # s wall, wait for the planner service
    stale_timeout_s: 0.1          # s wall without a sensor sample -> coils at 0 V, diagnostic ERROR
    rest_tolerance_m: 1.0e-4      # m, a move starts only this close to a resting position
    n_sigma: 4                    # sigma parameters of on-demand plans
    feedback_period_s: 0.005      # s plant time between MoveTo feedback messages
    command_delay_samples: 3      # real time: = the plant's command_delay_samples (compensated by prediction); 0 under sim time
    cpu_core: -1                  # core of this process and its threads; -1 = any
    executor: events              # events (rclpy.experimental.EventsExecutor, ~2x the default in bench/) | default
