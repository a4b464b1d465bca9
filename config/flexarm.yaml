# Shared Flexarm parameters: model, controller, observer and monitor.
#
# ROS 2 parameter file: the `/**` wildcard gives every node of the suite the same
# values. The offline core (flexarm_ros.core.params) reads the same file.
# Model numbers: De Luca et al., CDC 1990 (the paper's reference [19]); gains and
# thresholds: Gaz et al., CDC 2022, eqs. (21), (22) and Sec. V-B.
/**:
  ros__parameters:
    model:
      l1: 0.3            # link 1 length [m]
      l2: 0.7            # forearm length [m]
      J1: 0.447          # rigid-body inertia term of link 1 [kg m^2]
      J2: 0.303          # rigid-body inertia of the forearm about joint 2 [kg m^2]
      h1: 0.336          # coupling link-1 motion / mode 1
      h2: 0.126          # coupling link-1 motion / mode 2
      h3: 0.195          # rigid coupling link 1 / forearm (m2 d2 l1)
      dphi10: 5.74       # mode-1 shape slope at the forearm base [1/m]
      dphi20: 11.64      # mode-2 shape slope at the forearm base [1/m]
      phi1e: -1.446      # mode-1 shape value at the tip
      phi2e: 1.369       # mode-2 shape value at the tip
      f1: 4.716          # first bending eigenfrequency [Hz]
      f2: 14.395         # second bending eigenfrequency [Hz]
      zeta1: 0.07        # modal damping ratio, mode 1
      zeta2: 0.03        # modal damping ratio, mode 2
    controller:
      kp: [3.0, 1.0]     # PD proportional gains, eq. (21)
      kd: [1.5, 1.0]     # PD derivative gains, eq. (21)
    observer:
      field: closed_loop # vector field of the observability map: closed_loop (paper) | open_loop
      gamma: [6.0, 11.0, 6.0, 3.0, 2.0]   # observer gains, eq. (22)
      eta: 0.05          # Algorithm 1: DLS threshold on min eig(J^T J) (bench/calibrate.py)
      sigma: 3.0         # Algorithm 1: DLS damping (bench/calibrate.py)
    monitor:
      threshold: 0.05    # epsilon bar [rad^2]
      dwell: 1.5         # t_d [s]
      detector: paper    # paper | residual | both (the residual detector and isolation)
      residual_threshold: [0.008, 0.012]  # constant part of the bounds [N m] (campaign residual_floor)
      residual_relative: 0.1             # bound = threshold + relative x low-passed |u|
      residual_elastic: [0.01, 0.0]      # + elastic x low-passed |k delta| (campaign residual_design)
      residual_dwell: 0.05               # [s]
      residual_activation: 2.0           # least time below the bounds before the first 1 -> 2 [s]
      residual_window: 0.5               # isolation window [s]
      residual_velocity_noise: 1.0e-3    # filter white accelerations [rad^2/s^3]
      residual_disturbance_noise: 1.0e-3 # random walk of d [N^2 m^2/s]
