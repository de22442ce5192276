# Reference mirror normal of the sphere action controller (topic sphere/reference, latched).
# Constant: one normal and no times. Time-varying: normal[i] at start_time + t[i]; the
# controller interpolates (x, y) linearly and holds the end values before and after.
# A reference tilted more than sphere.controller.max_reference_tilt_rad (40 deg) from the
# vertical is clamped onto that cone, with a warning.
std_msgs/Header header
builtin_interfaces/Time start_time   # plant time of t = 0
float64[] t                          # s after start_time, strictly increasing; empty if constant
geometry_msgs/Vector3[] normal       # unit normals, z > 0, plant frame; one per t (or exactly one)
