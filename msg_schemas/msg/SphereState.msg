# Ground truth of the sphere micromirror (simulator only; a controller must never need it).
std_msgs/Header header
geometry_msgs/Vector3 normal         # mirror surface normal, unit vector, plant frame
float64[] angles                     # Cardan angles alpha, beta, gamma, rad
float64[] beam_voltage               # applied voltages, V, length 4
bool settled                         # the sphere is at rest (no kick in progress)
