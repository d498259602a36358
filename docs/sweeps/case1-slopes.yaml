# Case 1 under ramp attacks of growing slope, started at different times: what does each method do?
# 5 slope scales x 4 start times x 3 methods = 60 runs, one design (attacks are not a design input).
#   phalanx sweep docs/sweeps/case1-slopes.yaml --out runs/case1-slopes --plots
base: paper-case1
methods: [resilient, no-compensation, standard]
duration_s: 20
grid:
  attacks.*.signal.slope: [[0.1, 0.2], [0.3, 0.6], [0.5, 1.0], [1.0, 2.0], [2.0, 4.0]]
  attacks.*.start_s: [0.0, 2.0, 5.0, 10.0]
