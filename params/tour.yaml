# The demo tour: rest -> 2.5 mm (kick) -> 5 mm -> 2.5 mm -> rest (Setup 1).
tour:
  ros__parameters:
    goals: ["0", "1", "0", "rest"]   # equilibrium indices (0 = lowest stable) or "rest"
    kick_voltage_v: -1.0             # V for moves from rest; -1 = as planned (library / optimised)
    tolerance_m: 2.0e-5              # m, final position error a transition must meet
    dwell_s: 0.02                    # s plant time watching the coils off after each move
    switch_off_delay_s: 0.0025       # s from the switch-off to that watch (real time: command delay)
    out_dir: ""
    timeout_s: 300.0
