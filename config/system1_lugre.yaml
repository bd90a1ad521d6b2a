# System 1 of the paper (Section 4, Figs. 1-6): m = 0.0022 kg·m², LuGre friction with the
# direction-dependent columns of Table 1, T = 1 ms, x_d = sin t, kp = 5, kd = 1.
# PD alone (Figs. 1-2) as given; PD + SVM (Figs. 3-6): compensator svm and a model_path
# (the main command's --model does that).
/**/plant_node:
  ros__parameters:
    system: lugre
    mass: 0.0022
    friction:
      sigma0: 260.0
      sigma1: 0.6
      sigma2_pos: 0.0176
      sigma2_neg: 0.0189
      alpha0_pos: 0.28
      alpha0_neg: 0.29
      alpha1_pos: 0.06
      alpha1_neg: 0.04
      alpha2_pos: 0.001
      alpha2_neg: 0.01
    sample_period: 0.001
    clock_mode: paced           # the plant waits for each command (realtime: wall-clock deadlines)
    real_time_factor: 1.0       # paced: at most real time (0: as fast as the loop answers)
    command_timeout: 1.0        # paced: zero torque for a sample not answered within this [s]
    watchdog_timeout: 0.02      # realtime: zero torque after this long without a command [s]

/**/controller_node:
  ros__parameters:
    kp: 5.0
    kd: 1.0
    compensator: pd             # pd, pid, coulomb_viscous, stribeck, lugre_observer, svm
    ki: 6.25                    # compensator pid: kp²/(4·kd), no overshoot from the integral
    integral_limit: 1.0         # compensator pid: anti-windup clamp on |ki·∫e dt| [N·m]
    compensation_input: measured
    model_path: ""
    reference:
      type: sine
      amplitude: 1.0
      frequency: 1.0
      offset: 0.0
    stale_state_timeout: 0.1
    nominal_mass: 0.0022        # the plant's m: gains that make the sampled loop unstable are refused
    sample_period: 0.001
    max_stamp_jump: 1.0
