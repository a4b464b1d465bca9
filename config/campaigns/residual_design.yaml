# Design of the residual detector's elastic bound term (monitor.residual_elastic):
# the events of residual_detector.yaml drawn with another seed, 320 runs; the term is
# chosen on these runs by `python bench/residual_elastic.py residual_design`, then
# evaluated on residual_detector (seed 2022), which it has not seen.
name: residual_design
description: >-
  Design runs for the residual detector's elastic term (another seed than
  residual_detector's evaluation). The paper's monitor (threshold x dwell grid
  around 0.05 rad^2, 1.5 s) and the residual detector with isolation (threshold scale x dwell grid around its
  shipped setting) on the same runs: random actuator faults and collisions
  starting between 8 and 20 s of a 30 s run, a fifth of the runs nominal.
base: actuator_fault
runs: 320
seed: 2020
duration: 30.0
attribution_window: 5.0
events:
  kinds: {none: 0.2, actuator_fault: 0.4, collision: 0.4}
  start: [8.0, 20.0]
  actuator_fault:
    motors: [1, 2]
    modes: [efficiency, stuck, zero, bias]
    efficiency: [0.0, 0.8]
    bias: [0.2, 1.0]
    duration: null
  collision:
    links: [1, 2]
    position: [0.2, 1.0]
    force: [0.5, 3.0]
    duration: [0.5, 3.0]
    mapping: paper
sensors:
  profiles: [realistic]
detector:
  threshold: [0.005, 0.01, 0.02, 0.05, 0.1, 0.2]
  dwell: [0.25, 0.5, 1.0, 1.5, 2.0]
residual:
  scale: [0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0]
  dwell: [0.0, 0.02, 0.05, 0.1, 0.2]
model_perturbation: {J1: 0.05, J2: 0.05, h1: 0.05, h2: 0.05, h3: 0.05, f1: 0.05, f2: 0.05}
