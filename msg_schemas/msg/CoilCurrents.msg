# Solenoid current measurement (magnetic actuator), one per sample.
std_msgs/Header header
# Current of solenoid k (k = 0 lowest), A. Length = number of solenoids.
# Positive current gives an upward force below the solenoid centre (eq. 9).
float64[] current
