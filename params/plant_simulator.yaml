# Plant-simulator node: the hardware's stand-in. The topics, types, units, rates and
# limits it offers are documented in msg_schemas/README.md (the hardware contract).
# Physical parameters: params/magnetic_actuator.yaml. SI units throughout.
plant_simulator:
  ros__parameters:
    actuator: magnetic                # which rig this instance emulates: magnetic | sphere (one per process)
    setup: setup1                     # Table 2 setup (magnetic.setups.names)
    # 2 kHz: 30x the fastest designed closed-loop pole of Table 4 (|p_i| = 412 rad/s,
    # 66 Hz), so a zero-order-hold controller keeps the intended poles; T_kick = 1 ms
    # spans two samples; and a lock-step loop across two rclpy processes sustains
    # about 2,000 samples per second on this kind of machine (NOTES).
    sample_rate_hz: 2000.0
    clock_mode: lockstep              # realtime (wall clock) | lockstep (the plant publishes /clock)
    seed: 1                           # sensor noise and kick scatter
    initial_state: rest               # rest (on the piezo) | equilibrium0, equilibrium1, ...
    cmd_timeout_s: 0.01               # watchdog: no valid coil command for this long (plant time) -> 0 V
    stale_command_s: 0.005            # a command stamped older than this (realtime) is rejected
    command_delay_samples: 3          # realtime: the answer to sample k is applied from sample k + this (1.5 ms: covers the measured rclpy round trip; msg_schemas/README.md)
    lockstep:
      handshake_timeout_s: 5.0        # wall s to wait for a sample's command, then it is lost and the run no longer reproducible (generous: a loaded machine stalls for over 1 s now and then)
      wait_for_first_command: true    # hold t = 0 until the first command arrives (PX4 SITL style)
      wait_for_subscribers: 0         # hold t = 0 until each sensor topic has this many subscribers (2: controller + recorder, so a recording has the run from sample 0); 0 = do not wait
    sensors:
      position_noise_m: 2.0e-6        # 1-sigma, Gaussian (an optical/Hall position sensor, ~um class)
      position_resolution_m: 5.0e-7   # quantisation step
      current_noise_a: 1.0e-5         # 1-sigma, Gaussian (10 uA against ~10 mA working currents)
      current_resolution_a: 1.0e-6    # quantisation step
      latency_samples: 0              # measurement delay, whole samples
    kick:
      scatter_rel: 0.02               # 1-sigma relative scatter of the effective kick (random tube impacts, Section 3.2)
    publish_ground_truth: true        # magnetic/ground_truth (never needed by controllers)
    diagnostics_period_s: 0.1         # /diagnostics period, plant time
    executor: events                  # events (rclpy.experimental.EventsExecutor) | default (SingleThreadedExecutor)
    cpu_core: -1                      # core of this process and its threads; -1 = any (`kickcatch launch` pins real-time graphs: README)
    # actuator: sphere (the micromirror; physical parameters: params/sphere_actuator.yaml)
    sphere:
      fidelity: full                  # full (28-state model, run it in lock-step) | discrete (eq. 52 table, fast)
      sample_rate_hz: 1000.0          # kicks settle in 50-80 ms, rocking period ~23 ms: >20 samples per period
      normal_noise: 1.0e-4            # 1-sigma of each measured normal component (~1 % of a kick)
      mismatch:
        direction_deg: 0.0            # Section 5: kick-direction error (counter-clockwise from above)
        width_scale: 1.0              # Section 5: scale of each kick's rotation width
