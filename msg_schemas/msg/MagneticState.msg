# Ground-truth state of the magnetic actuator, eq. (13). For analysis and tests only:
# a controller must never need it, and a hardware driver does not publish it.
std_msgs/Header header
float64 position            # proof-mass centre height z, m
float64 velocity            # dz/dt, m/s
float64[] current           # solenoid currents i_k, A
float64 piezo_deflection    # piezo deformation d, m
float64 piezo_velocity      # dd/dt, m/s
float64[] coil_voltage      # applied (saturated) solenoid voltages, V
float64 piezo_voltage       # applied piezo voltage at the sample time, V
float64 contact_force       # proof-mass / piezo contact force F_c (eq. 10), N
float64 energy              # mechanical + magnetic + coil energy, J
