# Experiment C of Gaz et al., CDC 2022: loss of efficiency of motor 1.
# Controller, observer and monitor settings come from config/flexarm.yaml.
name: actuator_fault
description: >-
  Experiment C (actuator fault): from t = 12 s motor 1 delivers only 10 % of
  the requested torque, until the end of the run. The paper reports that the
  monitor flag F switches from 2 to 3 almost 3 s after the fault and that both
  outputs leave their references (the fault is detected, not isolated).
duration: 40.0
dt: 0.001
# (theta1, theta2, delta1, delta2, theta1_dot, theta2_dot, delta1_dot, delta2_dot)
initial_state: ['pi/8', '-pi/8', 0.01, 0, 'pi/20', 0, 0, 0]
observer_initial_state: [0, 0, 0, 0, 0, 0, 0, 0]
events:
  - type: actuator_fault
    start: 12.0
    end: null          # until the end of the run
    motor: 1
    mode: efficiency
    efficiency: 0.1
