# Physical parameters of the magnetic multistable actuator (first paper:
# Olbrich et al., Actuators 2021, 10, 183). Every value in SI units; the
# paper's table or equation is named beside it. Shared by every node that
# models the actuator (plant simulator, controller, planner) through the
# ROS 2 wildcard node name.
#
# Position convention: z is the height of the proof-mass CENTRE in metres.
# z = 0 is the centre of the proof mass resting on the undeformed piezo
# (so the piezo surface is at z = -proof_mass.height_m / 2). Ring-magnet
# and solenoid positions are the heights of their CENTRES in that frame.
/**:
  ros__parameters:
    magnetic:
      gravity_m_per_s2: 9.81                 # standard gravity
      proof_mass:
        height_m: 1.0e-3                     # Table 1, 1 mm
        radius_m: 0.5e-3                     # Table 1, outer radius 0.5 mm
        mass_kg: 3.77e-6                     # Table 1, 3.77 mg
        friction_n_s_per_m: 2.5e-4           # Table 3 "f (proof mass)" = c_f of eq. (7)
      ring_magnet:
        height_m: 0.5e-3                     # Table 1, 0.5 mm
        inner_radius_m: 1.5e-3               # Table 1, 1.5 mm
        outer_radius_m: 2.2e-3               # Table 1, 2.2 mm
      solenoid:
        inner_radius_m: 0.8e-3               # Table 3, 0.8 mm
        outer_radius_m: 1.2e-3               # Table 3, 1.2 mm
        height_m: 1.5e-3                     # Table 3, 1.5 mm
        turns: 1222                          # Table 3
        resistance_ohm: 281.0                # Table 3, R_k of eq. (1)
        self_inductance_h: 3.9e-3            # Table 3, L_k of eq. (1)
        mutual_inductance_h: 2.0e-3          # Table 3, L_jk of eq. (2), adjacent coils only
        max_voltage_v: 24.0                  # not in the paper: driver rail, |u_k| <= 24 V (85 mA at R)
        # Back-EMF of the moving magnet, u_emf,k = -f_em,k(z) z_dot (reciprocity of eq. 9).
        # Eq. (1) of the paper omits it; with it the model conserves energy exactly.
        back_emf: true
      piezo:
        blocking_force_n: 360.0              # Table 3, F_max of eqs. (5)-(6)
        max_voltage_v: 100.0                 # Table 3, U_max of eqs. (5)-(6)
        stiffness_n_per_m: 1.1e6             # Table 3, k_A of eq. (3)
        mass_kg: 1.8e-3                      # Table 3, M of eq. (3)
        damping_n_s_per_m: 25.0              # Table 3, c_A of eq. (3)
        tau1_s: 1.0e-4                       # Section 2.2.1, tau_1 = 0.1 ms of eq. (14)
        tau2_s: 2.5e-3                       # Section 2.2.1, tau_2 = 2.5 ms of eq. (14)
      contact:
        stiffness_n_per_m: 4.5e6             # Table 3, k_c of eq. (12)
        transition_force_n: -1.0             # Table 3, F* = m g of eq. (12); -1 means "use m g"
        damping_s_per_m: 3.0                 # Table 3, r_d of eq. (11)
        # Not in the paper: a cap closing the glass tube, same contact law as the piezo,
        # so that a hard kick cannot throw the proof mass out of the modelled range.
        tube_cap_m: 14.0e-3                  # height of the proof-mass centre touching the cap
      forces:
        z_min_m: -1.0e-3                     # force table range (covers piezo contact)
        z_max_m: 15.0e-3                     # force table range (covers the tube cap)
        z_step_m: 2.0e-5                     # table spacing, splines interpolate between
        rbf_centres: 60                      # eta of eq. (37)
        rbf_width_m: 6.0e-4                  # beta of eq. (37); 0.6 mm fits 10x better than 0.4 mm, cond ~1e5
      # Table 2: remanences (T) and ring-magnet centre heights (m). Setup 3's fourth ring is
      # printed as "B_r,pm,3" twice in the paper; it is read as B_r,pm,4.
      # Solenoid centres: Table 3 gives 2.2 mm and 4.7 mm for Setup 1 (and Setup 2, same resting
      # heights). For Setups 3-4 the paper gives none; we continue the pitch of 2.5 mm.
      setups:
        names: [setup1, setup2, setup3, setup4]
        setup1:
          proof_mass_remanence_t: 0.1        # Table 2, B_r,p
          ring_remanence_t: [0.12, 0.1]      # Table 2, B_r,pm,1..2
          ring_position_m: [1.592e-3, 3.296e-3]
          solenoid_position_m: [2.2e-3, 4.7e-3]     # Table 3
          design_equilibria_m: [2.5e-3, 5.0e-3]     # Section 3.1, "integral multiples of 2.5 mm"
        setup2:
          proof_mass_remanence_t: 0.2
          ring_remanence_t: [0.2, 0.2, 0.2]
          ring_position_m: [1.225e-3, 3.746e-3, 6.338e-3]
          solenoid_position_m: [2.2e-3, 4.7e-3]
          design_equilibria_m: [2.5e-3, 5.0e-3]     # Fig. 4b; a third, unintended one above 7 mm
        setup3:
          proof_mass_remanence_t: 0.2
          ring_remanence_t: [0.2, 0.2, 0.2, 0.2]
          ring_position_m: [1.143e-3, 3.807e-3, 6.223e-3, 8.868e-3]
          solenoid_position_m: [2.2e-3, 4.7e-3, 7.2e-3]
          design_equilibria_m: [2.5e-3, 5.0e-3, 7.5e-3]   # Fig. 5a
        setup4:
          proof_mass_remanence_t: 0.2
          ring_remanence_t: [0.2, 0.2, 0.2, 0.2, 0.2]
          ring_position_m: [1.283e-3, 3.670e-3, 6.344e-3, 8.701e-3, 11.42e-3]
          solenoid_position_m: [2.2e-3, 4.7e-3, 7.2e-3, 9.7e-3]
          design_equilibria_m: [2.5e-3, 5.0e-3, 7.5e-3, 10.0e-3]  # Fig. 5b
