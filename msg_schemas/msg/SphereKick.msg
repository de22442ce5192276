# One decision of the sphere action controller (topic sphere/controller/kick), sent when the
# kick's outcome is known (the sphere rests again) or, for a rest decision, when it is made.
# Angles in rad, normals as unit vectors in the plant frame, intensity u_K in [0, 1].
std_msgs/Header header               # stamp of the measurement the outcome was taken from
builtin_interfaces/Time decision_time   # stamp of the measurement the decision was made on
uint32 index                         # kicks so far (this one included)
bool kick                            # false: resting (Phi <= Phi_min)
string mode                          # basic | extended
int32 action                         # 0..3 (Fig. 7 turns; the closest one when resting)
float64 intensity                    # u_K of the kick (high pair at 35 + 45 u_K V)
float64 theta                        # eq. (56): direction of the error
float64 phi                          # eq. (55): error angle at the decision
float64 sigma                        # kick direction the decision used
float64 psi_target                   # Psi* of Fig. 11
float64 psi_predicted                # h_a(u_K), eq. (59)
float64 psi_achieved                 # measured rotation of the kick (NaN when resting)
float64 sigma_achieved               # measured direction of the kick (NaN when resting / too small)
float64 phi_after                    # error angle when the sphere rests again (NaN when resting)
geometry_msgs/Vector3 normal_before
geometry_msgs/Vector3 normal_after
geometry_msgs/Vector3 reference      # after clamping
bool reference_clamped
bool learned
bool timed_out                       # the kick did not come to rest within kick_timeout_s
string reason
