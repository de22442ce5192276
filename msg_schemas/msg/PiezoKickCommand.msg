# Piezo kick command (magnetic actuator) as a waveform description: its 0.1 ms edge
# is far faster than the control rate, so it cannot be streamed as samples of the loop.
uint8 SHAPE_DOUBLE_EXPONENTIAL = 0   # eq. (14)-(15) with peak_voltage, tau1, tau2
uint8 SHAPE_SAMPLES = 1              # zero-order hold of samples every sample_period
std_msgs/Header header
# Plant time at which the kick starts; zero means at the start of the next sample.
builtin_interfaces/Time start_time
uint8 shape
# SHAPE_DOUBLE_EXPONENTIAL: peak voltage U_p, V (0..U_max = 100 V), time constants, s.
float64 peak_voltage
float64 tau1
float64 tau2
# SHAPE_SAMPLES: voltages, V (each 0..U_max), and their spacing, s (> 0).
float64 sample_period
float64[] samples
