# A move of the magnetic actuator as a topic (same meaning as the MoveTo action's goal), so
# that it is recorded in a bag and replayed with the sensor samples.
# header.stamp: when it was sent; the move starts with the first sensor sample stamped at or
# after start_time (plant clock).
int32 REST = -1
std_msgs/Header header
builtin_interfaces/Time start_time
int32 goal_index                 # stable-equilibrium index (0 = lowest) or REST
float64 kick_voltage             # V; NaN = as the library plans, 0 = no kick
