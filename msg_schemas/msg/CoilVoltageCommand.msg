# Solenoid voltage command (magnetic actuator), held until the next command (zero-order hold).
# header.stamp: the stamp of the measurement this command answers. In lockstep the
# plant advances one sample only after the command stamped with the current sample time.
std_msgs/Header header
# Voltage u_k across solenoid k, V (eq. 1). Length = number of solenoids.
# Saturated by the plant at +-max_voltage (params/magnetic_actuator.yaml).
float64[] voltage
