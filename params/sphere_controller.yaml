# Sphere action controller node (second paper, Sections 4.2-5). SI units; angles in rad.
# The controller's own settings (mode, Phi_min, learning rates, width network) are under
# sphere.controller in params/sphere_actuator.yaml (Table A1); the settle detection and the
# primitive pulse pattern are sphere.loop.* (kickcatch_ros/sphere/kick_loop.py, LOOP_SPECS).
sphere_controller:
  ros__parameters:
    reference: [0.0, 0.0, 1.0]        # initial constant reference normal (3,) until sphere/reference
    stale_timeout_s: 0.05             # s wall without a measurement -> no kick, diagnostic ERROR
    answer_samples: true              # 0 V on sphere/cmd/beam_voltage per sample (the lock-step handshake)
    state_file: ""                    # learned state (JSON): ~/save_state writes it
    load_state: false                 # start pre-learned from state_file
    state_dir: ""                     # ~/save_state writes requested paths only in here
    wait_for_reference: false         # true: no answer (lock-step: no plant time) before a sphere/reference message
    diagnostics_period_s: 0.1         # s wall between /diagnostics messages
    cpu_core: -1                      # core of this process and its threads; -1 = any
    executor: events                  # events (rclpy.experimental.EventsExecutor) | default
    sphere:
      loop:
        settle:
          hold_s: 0.02                # s of measurements that must be at rest (> half the ~23 ms rocking period)
          rate_rad_s: 0.0872664626    # 5 deg/s, largest fitted rate of turn at rest (the plant's settle rule)
          band: 5.0e-4                # largest deviation from the fitted line, normal units (5 x 1e-4 sensor noise)
          min_wait_s: 0.06            # s after a program's start before its outcome is watched (kicks settle in 47-72 ms)
        kick_timeout_s: 0.3           # s, a kick not at rest by then: reported, not learned from
        max_gap_s: 0.005              # s of plant time between samples beyond which the window restarts
        grid:                         # the primitive pulses (Section 4.1; = the plant's PrimitiveGrid)
          v_low_v: 35.0               # V, low pair (beams a, a+1)
          v_max_v: 80.0               # V, high pair at u_K = 1 (Section 4.1 maximum)
          width_low_s: 0.002          # s
          width_high_s: 0.002         # s
          delay_s: 0.0                # s, high pair's rising edge after the low pair's
