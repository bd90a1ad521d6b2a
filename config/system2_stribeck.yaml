# System 2 of the paper (Section 4, Figs. 7-12): m = 0.0026 kg·m², set-valued Stribeck friction
# (30)-(32) with Table 2, T = 1 ms; the controller settings of system 1 unchanged
# (x_d = sin t, kp = 5, kd = 1; with --model, the SVM trained on system 1).
/**/plant_node:
  ros__parameters:
    system: stribeck
    mass: 0.0026
    friction:
      b_pos: 0.0828
      b_neg: 0.0790
      fs_pos: 0.5735
      fs_neg: 0.5123
      fc_pos: 0.3990
      fc_neg: 0.3887
      vs_pos: 0.0688
      vs_neg: 0.0817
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
    nominal_mass: 0.0026        # the plant's m: gains that make the sampled loop unstable are refused
    sample_period: 0.001
    max_stamp_jump: 1.0
