# Proof-mass position measurement (magnetic actuator), one per sample.
# header.stamp: time the sample was taken (plant clock; /clock in lockstep).
std_msgs/Header header
# Height of the proof-mass centre above its rest on the undeformed piezo, m.
# Includes the sensor's noise, quantisation and latency.
float64 position
