# Which attacks are stealthy against which detector, and what do they cost the formation?
# Case 1 with Gaussian sensor noise (std 0.05 on every output, per tick) and a residual detector on
# every follower's innovation, armed at 5 s (after the initial estimation transient); the attack
# (the same signal on every sensor) starts at 10 s. Each row says whether it was detected
# (`detected`, `time_to_detect_s`), how often the detector alarmed while the attack was in force
# against how often without it (`detection_rate` vs `false_alarm_rate`: an attack is stealthy when
# the first is no higher than the second) and what it cost (`E_final`, `E_max`).
# 2 detectors x 5 attacks x 3 noise seeds x 3 methods = 90 runs of 30 s, one design (~2 min on 2 cores).
#   phalanx sweep docs/sweeps/case1-detectors.yaml --out runs/case1-detectors
base: paper-case1
methods: [resilient, no-compensation, standard]
duration_s: 30
set:
  sensor_noise: {std: [0.05, 0.05]}
  detector: {kind: chi2, params: {}, start_s: 5.0}   # chi2 at its default false-alarm rate, 1e-3 per tick
  attacks.*.start_s: 10.0
grid:
  detector.kind: [chi2, cusum]
  attacks.*.signal:
    - {kind: none}                                   # the false-alarm baseline
    - {kind: ramp, slope: [0.1, 0.2]}                # the paper's agent-1 slope, on every agent
    - {kind: ramp, slope: [0.01, 0.02]}              # ten times slower
    - {kind: bias, value: [0.05, 0.05]}              # one noise standard deviation
    - {kind: sine, amplitude: [0.1, 0.1], frequency_hz: 0.5}   # inside resilient's amplified band
random:                                              # three draws of the noise: what is chance, what is not
  n: 3
  seed: 20
  params:
    sensor_noise.seed: {randint: [0, 1000000]}
