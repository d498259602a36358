# Case 1 under ramp attacks of growing slope: where does each method hold?
# 3 slope scales x 2 start times x 10 seeds of netem (no design input) x 2 methods = 120 runs, one design.
#   phalanx sweep docs/sweeps/case1-slopes.yaml --out runs/case1-slopes --plots
base: paper-case1
methods: [resilient, no-compensation]
duration_s: 20
grid:
  attacks.*.signal.slope: [[0.1, 0.2], [0.5, 1.0], [2.0, 4.0]]
  attacks.*.start_s: [0.0, 5.0]
random:
  n: 10
  seed: 7
  params:
    seed: {randint: [0, 1000000]}
