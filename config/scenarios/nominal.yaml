# Experiment A of Gaz et al., CDC 2022: nominal run, no fault, no collision.
# Controller, observer and monitor settings come from config/flexarm.yaml.
name: nominal
description: >-
  Experiment A (nominal): the arm tracks the sinusoidal reference of eq. (20)
  from x0 = (pi/2, pi/2, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01) with the observer
  started at zero. The paper reports that the estimate converges in about 12 s
  and that the monitor flag F goes from 1 to 2 and stays 2.
duration: 40.0
dt: 0.001
# (theta1, theta2, delta1, delta2, theta1_dot, theta2_dot, delta1_dot, delta2_dot)
initial_state: ['pi/2', 'pi/2', 0.1, 0.1, 0.1, 0.1, 0.01, 0.01]
observer_initial_state: [0, 0, 0, 0, 0, 0, 0, 0]
events: []
