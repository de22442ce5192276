# Magnetic rig driver: the rig's I/O board in the plant simulator's place. It offers the
# contract of msg_schemas/README.md (topics, types, units, rate, command rules, watchdog,
# diagnostics) except what only a simulator has (ground truth, reset, lock-step).
# The sampling and command parameters mean what they mean for the plant simulator
# (params/plant_simulator.yaml); a rig states its own values. SI units throughout.
magnetic_driver:
  ros__parameters:
    device: ""                        # the I/O board: a kickcatch_ros.magnetic.device.MagneticDevice class as module:Class (required)
    device_config: ""                 # string handed to the device class's constructor (a port, an address, a file); "" = its default
    sample_rate_hz: 2000.0            # Hz, sensor and command sample rate (the contract's 2 kHz)
    clock_mode: realtime              # realtime only: a rig cannot wait for a lock-step handshake
    cmd_timeout_s: 0.01               # watchdog: no valid coil command for this long -> 0 V written to the device
    stale_command_s: 0.005            # a command stamped older than this is rejected
    command_delay_samples: 3          # the answer to sample k is applied from sample k + this (1 for a DAC updating at the next sample and a fast enough controller; = the controller's)
    diagnostics_period_s: 0.1         # /diagnostics period, s
    executor: events                  # events (rclpy.experimental.EventsExecutor) | default (SingleThreadedExecutor)
    cpu_core: -1                      # core of this process and its threads; -1 = any
