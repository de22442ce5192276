# Streamed beam-voltage setpoints (sphere micromirror), held until the next command.
# header.stamp: the stamp of the measurement this command answers (lock-step handshake).
std_msgs/Header header
# Voltage on electrode k = 0..3 (beams numbered as Fig. 2b: 0 left, then clockwise from
# above), V. Length 4. Saturated by the plant to [0, 80 V].
float64[] voltage
