# Experiment D of Gaz et al., CDC 2022: two collisions, at the elbow and at the tip.
# The paper does not restate x0 for this experiment; the one of experiment C is used.
# Controller, observer and monitor settings come from config/flexarm.yaml.
name: collisions
description: >-
  Experiment D (collisions): a force F = -(1, 1) N acts at the elbow O1 for
  10-12 s, then at the deformed tip O2e for 25-27 s, mapped to joint torques
  as in the paper. The paper reports that each collision is detected within
  slightly less than 2 s and that each lasts about 5 s in the flag F (the real
  contacts last 2 s).
duration: 40.0
dt: 0.001
# (theta1, theta2, delta1, delta2, theta1_dot, theta2_dot, delta1_dot, delta2_dot)
initial_state: ['pi/8', '-pi/8', 0.01, 0, 'pi/20', 0, 0, 0]
observer_initial_state: [0, 0, 0, 0, 0, 0, 0, 0]
events:
  - type: collision
    start: 10.0
    end: 12.0
    preset: O1
    force: [-1.0, -1.0]
    mapping: paper
  - type: collision
    start: 25.0
    end: 27.0
    preset: O2e
    force: [-1.0, -1.0]
    mapping: paper
