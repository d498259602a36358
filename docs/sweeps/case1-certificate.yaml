# Where does Theorem 1 say Case 1 holds, and where does it hold? The disconnected share (π of the
# generated schedule) against κ0, over random switching schedules: 6 x 5 points x 4 schedules =
# 120 runs, 120 designs (the schedule and κ0 are design inputs).
#   phalanx sweep docs/sweeps/case1-certificate.yaml --out runs/case1-certificate --plots
base: paper-case1
methods: [resilient]
duration_s: 20
set:
  controller.K0: null            # design K0 (Theorem 1): the printed K0 fails the first LMI everywhere
  schedule.segments: null
  schedule.generate: {topologies: [G1, G2, G3], tau_a: 1.0, pi: 0.03, seed: 0}
grid:
  schedule.generate.pi: [0.0, 0.02, 0.04, 0.06, 0.08, 0.12]
  controller.K0_design.kappa0: [1.2, 1.5, 1.8, 2.1, 2.4]
random:
  n: 4
  seed: 7
  params:
    schedule.generate.seed: {randint: [0, 100000]}
