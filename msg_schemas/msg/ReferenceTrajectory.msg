# A planned transition of the magnetic actuator, uniformly sampled (first paper, eqs. 25, 34).
# The flat output is the proof-mass height z; v = z''' is held over each interval.
std_msgs/Header header
float64 sample_period        # s, spacing of the samples below
float64[] time               # s, from 0 (tracking starts, T_kick after a kick) to T_f
float64[] position           # z, m
float64[] velocity           # z', m/s
float64[] acceleration       # z'', m/s^2
float64[] jerk               # v = z''', m/s^3 (eq. 25), held over [t_k, t_k+1)
uint32 n_coils
float64[] current            # predicted solenoid currents, A, row-major: N samples x n_coils
float64 kick_voltage         # V, piezo peak voltage U_p the plan assumes (0 = no kick)
