# The paper's detector under realistic sensors, over random faults and collisions.
# Each run is experiment C's setting (actuator_fault.yaml, its event replaced) plus one random event (or none),
# drawn from run i's own generator (seed, i): `flexarm-campaign SPEC --out DIR`.
name: paper_detector
description: >-
  Plant model within +-5 % of the nominal one (observer and controller nominal);
  actuator faults of every mode on either motor and collisions on either link
  (0.5-3 N, 0.5-3 s), starting between 8 and 20 s of a 30 s run; a fifth of
  the runs without any event, for the false-alarm rate. The paper's monitor
  setting (threshold 0.05, dwell 1.5 s) and a grid around it.
base: actuator_fault
runs: 500
seed: 2022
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
# Model mismatch: the plant's model drawn within +-5 % of the nominal one per run;
# the observer and the controller keep the nominal model.
model_perturbation: {J1: 0.05, J2: 0.05, h1: 0.05, h2: 0.05, h3: 0.05, f1: 0.05, f2: 0.05}
