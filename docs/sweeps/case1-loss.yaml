# Case 1 over a lossy, late network: every link loses each state with probability p and delivers
# the rest d ticks late (scenario fields, drawn with the scenario's seed; netem and the simulator
# run the same impairments). 5 loss probabilities x 3 delays x 2 methods = 30 runs, one design.
#   phalanx sweep docs/sweeps/case1-loss.yaml --out runs/case1-loss --plots
# Measured (resilient): the leader estimator's decay rate falls with p (0.072, 0.039, 0.024, 0.013,
# 0.004 /s at delay 0), every run converges; a delay of 20 ticks (20 ms) alone made it faster here
# (0.117 /s; not investigated further).
base: paper-case1
methods: [resilient, no-compensation]
duration_s: 20
grid:
  network.loss.p: [0.0, 0.3, 0.5, 0.7, 0.9]
  network.delay.ticks: [0, 5, 20]
