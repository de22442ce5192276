# Trajectory planner (first paper, Section 2.2.3; CasADi + IPOPT). SI units.
trajectory_planner:
  ros__parameters:
    setup: setup1
    max_wall_s: 20.0        # s, IPOPT max_wall_time / max_cpu_time of one run
    max_iter: 300           # IPOPT iteration limit
    default_n_sigma: 4      # s of eq. (36) when a request gives 0 (Section 3.2 uses four)
    w1: 1.0                 # 1/s, weight of T_f in eq. (28)
    w2: -1.0                # 1/(A^2 s), weight of the current integral; -1 = 1/i_max^2
