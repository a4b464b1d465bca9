# The residual detector's nominal noise floor, for its thresholds (monitor.residual_threshold):
# runs without any event, the plant within +-5 % of the nominal model, realistic sensors, a seed
# of their own (the evaluation campaign residual_detector.yaml draws with another).
# `flexarm-campaign residual_floor --out DIR`; the report gives the largest |d_hat| per joint.
name: residual_floor
description: >-
  Nominal runs (no event) under realistic sensors and +-5 % model mismatch: the
  largest estimated disturbance per joint over the monitored time is the noise
  floor the residual detector's thresholds are designed from.
base: actuator_fault
runs: 150
seed: 7
duration: 30.0
attribution_window: 5.0
events:
  kinds: {none: 1.0}
sensors:
  profiles: [realistic]
detector:
  threshold: [0.05]
  dwell: [1.5]
residual:
  scale: [1.0]
  dwell: [0.05]
model_perturbation: {J1: 0.05, J2: 0.05, h1: 0.05, h2: 0.05, h3: 0.05, f1: 0.05, f2: 0.05}
