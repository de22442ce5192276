# A pulse program for the four beams (sphere micromirror), executed by the plant with
# sub-sample timing: beam k is at amplitude[k] from start_time + delay[k] for width[k].
std_msgs/Header header
builtin_interfaces/Time start_time   # plant time of the program's origin; zero = next sample
float64[] amplitude                  # V per beam, length 4, each 0..80 V (saturated)
float64[] delay                      # s per beam after start_time, length 4, >= 0
float64[] width                      # s per beam, length 4, >= 0 (0 = beam off)
