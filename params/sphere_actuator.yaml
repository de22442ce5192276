# Physical parameters of the electrostatically actuated rotating sphere micromirror
# (second paper: Olbrich et al., Actuators 2022, 11, 90, Table A1). Every value in SI
# units; the paper's table or equation is named beside it. Shared by every node that
# models the sphere through the ROS 2 wildcard node name.
#
# Frames: inertial z points up; z = 0 is the beam suspension rest height z_0.
# beam.suspension_height of beam k is z_S,k (eq. 2), its angle phi_k (positive = tip up).
# Beam k's suspension sits at -(L_B + d_B/2) (cos delta_k, sin delta_k) (eq. 3); its tip
# points to the centre. Beams are numbered as in Fig. 2b: 1 = left, then clockwise seen
# from above (2 = hind/+y, 3 = right/+x, 4 = front/-y).
/**:
  ros__parameters:
    sphere:
      gravity_m_per_s2: 9.81                   # standard gravity
      max_voltage_v: 80.0                      # Section 4.1, "80 V to be the maximum voltage"
      beam:
        suspension_rest_m: 0.0                 # Table A1 z_0 = 0 um, eqs. (3), (5)
        tip_distance_m: 800.0e-6               # Table A1 d_B = 800 um (opposite tips)
        length_m: 1400.0e-6                    # Table A1 L_B = 1400 um
        width_m: 200.0e-6                      # Table A1 w_B = 200 um (lever width)
        mass_kg: 96.695e-9                     # Table A1 m_B = 96.695 ug
        # Table A1 prints J_B = 0.2665 g cm^2 = 2.665e-8 kg m^2, 4e5 x m_B L_B^2/3. We read
        # 0.2665 ug cm^2 (the "u" of the neighbouring ug lost): 2.665e-14 kg m^2 is EXACTLY the
        # inertia about the suspension of the beam the table describes (50 um silicon,
        # 2330 kg/m^3 -> m_B = 96.695 ug: electrode 500 x 1300 um + lever 900 x 200 um).
        # The printed value would put the beam's rotation mode at 4 Hz (sqrt(k_phi/J_B)),
        # so no 5 ms kick of Fig. 4 could happen; ours gives ~4 kHz.
        inertia_kg_m2: 2.665e-14               # J_B of eqs. (4), (15), see above
        cog_distance_m: 319.0e-6               # Table A1 L_cog = 319 um
        # Eqs. (14)-(15) print 0.5 m_B L_cog and 0.25 m_B L_cog^2, i.e. the Lagrangian of a
        # centre of gravity at 0.5 L_cog; eq. (2) puts it at L_cog. We integrate (14)-(15) as
        # printed (the paper's simulation model); 1.0 gives the reading of eq. (2).
        cog_lever_fraction: 0.5                # a = fraction * L_cog in eqs. (14)-(15)
        # Table A1 gives k_z = 35 "N"; eq. (5) 0.5 k_z (z_0 - z_S)^2 needs N/m.
        stiffness_z_n_per_m: 35.0              # k_z of eq. (5), 35 N/m
        stiffness_phi_n_m_per_rad: 20.0e-6     # Table A1 k_phi = 20 uN m, eq. (5)
        # Eq. (13) prints D_B = -[d_Bz z_S, d_Bphi phi] (positions); the units (N s, N m s)
        # and the word "damping" say velocities: D_B = -[d_Bz z_S_dot, d_Bphi phi_dot].
        damping_z_n_s_per_m: 30.0e-6           # Table A1 d_B,z = 30 uN s, eq. (13)
        damping_phi_n_m_s: 5.0e-9              # Table A1 d_B,phi = 5 nN m s, eq. (13)
        # delta_k of eqs. (2)-(3): beam 1 left (its tip points to +x), clockwise from above.
        direction_rad: [0.0, -1.5707963267948966, 3.141592653589793, 1.5707963267948966]
      electrode:
        length_m: 500.0e-6                     # Table A1 L_ES = 500 um, eqs. (8)-(10)
        width_m: 1300.0e-6                     # Table A1 w_ES = 1300 um, eq. (8)
        permittivity_f_per_m: 8.8541878128e-12 # epsilon_0 of eq. (8) (air gap)
      ground:
        position_m: -10.0e-6                   # Table A1 z_G = -10 um (10 um gap, Section 3.1)
        length_m: 1000.0e-6                    # Table A1 L_G = 1000 um, eq. (24)
        virtual_insulation_m: 1.5e-6           # Table A1 d_Iso = 1.5 um, eqs. (23)-(24)
      body:
        radius_m: 1000.0e-6                    # Table A1 r = 1000 um
        cut_angle_rad: 1.5707963267948966      # Table A1 phi = 90 deg, eqs. (A3)-(A6)
        mass_kg: 30.973e-6                     # Table A1 m_S = 30.973 mg (steel, 7850 kg/m^3)
        cog_offset_m: 49.7642e-6               # Table A1 d_cog, eq. (30); checked against geometry
        damping_rot_n_m_s: 0.1e-9              # Table A1 d_omega = 0.1 nN m s, eq. (22)
        damping_trans_n_s_per_m: 5.0e-3        # Table A1 d_xi = 5 mN s, eq. (22)
      contact:
        stiffness_n_per_m: 5.0e6               # Table A1 k_c = 5e6, eq. (26), N/m
        transition_force_n: 0.25               # Table A1 C = 0.25, eq. (26), N (R_a is a force)
        damping_s_per_m: 10.0                  # Table A1 r_d = 10, eq. (27), s/m
      friction:
        # Table A1 prints d_v = -0.05 and mu_c = -2. The signs belong to the paper's
        # convention Q = +F^D d|v_t|/dq_dot (eq. 50), under which only negative coefficients
        # oppose the slip. We store the magnitudes and apply the friction force against the
        # slip (Rayleigh sign), so every coefficient here must be >= 0.
        viscous_n_s_per_m: 0.05                # |d_v| of eq. (46), N s/m
        coulomb_coefficient: 2.0               # |mu_c| of eq. (47)
        coulomb_velocity_m_per_s: 0.1          # Table A1 v_c of eq. (47)
        stribeck_coefficient: 0.5              # Table A1 mu_s of eq. (48)
        stribeck_velocity_m_per_s: 0.1         # Table A1 v_s_hat of eq. (48)
        # Eq. (48) carries d_v v_s_hat in its amplitude, so that the total friction at v_s_hat
        # is exactly mu_s F_BS. That term gives the friction a slope (1 - e^0.5) d_v < 0 near
        # zero slip, which at the resting normal force (~80 uN per tip) outweighs Coulomb:
        # the friction would feed energy into a resting sphere. We drop it, so the Stribeck
        # term only reshapes the Coulomb part: F^D = d_v v + mu_c F tanh(v/v_c)
        # + (mu_s - mu_c tanh(v_s/v_c)) F (v/v_s) exp(0.5 - 0.5 (v/v_s)^2) >= 0 (checked).
        # With these values mu_s < mu_c tanh(1): F^D dips to mu_s F + d_v v_s_hat at v_s_hat.
        abs_epsilon_m2_per_s2: 1.0e-12         # epsilon of eq. (51), not in the paper: (1 um/s)^2
        # Not in the paper: the viscous part (46) does not scale with the contact force, so it
        # must be switched on by the contact itself; a C1 smoothstep over this penetration.
        viscous_activation_m: 1.0e-9
      capacitance:
        # RBF network of eq. (12), Section 3.1: 25 x 25 equidistant Gaussians; z is z_S,k.
        rbf_z_range_m: [-9.9e-6, 3.3e-6]       # c_z,i in [-9.9, 3.3] um
        rbf_phi_range_rad: [-14.5e-3, 4.5e-3]  # c_phi,j in [-14.5, 4.5] 1e-3
        rbf_count_z: 25                        # n_z
        rbf_count_phi: 25                      # n_phi
        rbf_width_z_m: 0.5e-6                  # sigma_z = 0.5 um
        rbf_width_phi_rad: 0.75e-3             # sigma_phi = 0.75e-3
        # Least-squares data (not in the paper): eq. (8) sampled on a grid this many times
        # denser than the centres, stopping fit_margin spacings inside the outer centres
        # (data at the very edge make the edge Gaussians ring), where both electrode ends keep
        # at least fit_min_gap_m and |phi| >= fit_exclude_rad (eq. (8)'s fringe term diverges
        # like ln(1/|phi|) at 0). Fit error against (8): see capacitance.fit_errors.
        fit_oversampling: 3
        fit_margin: 1.0
        fit_min_gap_m: 0.5e-6                  # the virtual insulation keeps gaps >= 1.5 um
        fit_exclude_rad: 1.0e-3
        fit_ridge: 1.0e-8                      # Tikhonov weight, relative to the data
      controller:
        # Action controller of Sections 4.2-5 (kickcatch_ros.sphere.action_control).
        mode: extended                         # basic (Section 4.2) or extended (Fig. 9 grey part)
        phi_min_rad: 8.726646259971648e-4      # Phi_min = 0.05 deg (Fig. 13 top; bottom 0.25 deg)
        learning_rate_direction: 0.9           # Table A1 alpha_sigma, eq. (61)
        learning_rate_bias: 0.1                # Table A1 alpha_b, eq. (62)
        learning_rate_weights: 0.1             # Table A1 alpha_w, eq. (63)
        # Eq. (63) is not unit-free: alpha_w carries angle / u_K^3. Table A1's 0.1 is read in
        # the paper's degrees, so alpha_w,SI = 0.1 x pi/180 rad (in rad one step in h(u_K)
        # would be up to ~7x the prediction error, divergent).
        learning_rate_weights_unit_rad: 0.017453292519943295   # 1 deg, the unit of alpha_w
        n_segments: 3                          # n_K of eqs. (59)-(60); knots 0.25, 0.5, 0.75
        u_k_min: 0.25                          # least intensity u_K (first knot), table range
        u_k_max: 1.0                           # largest intensity u_K (Section 4.2: u_K in [0, 1])
        initial_width_rad: 9.42477796076938e-3 # initial h(u_k_max) = 0.54 deg (Section 4.1)
        # Not in the paper: floor of h' in dh^-1/dw of eq. (63) (flat or falling segments),
        # rad per unit u_K; ~8 % of the initial slope 0.72 deg per unit u_K.
        min_slope_rad: 1.0e-3
        # Not in the paper: kicks turning the normal less than this (0.02 deg, ~2.5 x the
        # plant's default sensor noise of a difference) teach h but not sigma (61).
        min_learning_motion_rad: 3.490658503988659e-4
        max_reference_tilt_rad: 0.6981317007977318   # 40 deg workspace (Section 5); beyond: clamped
