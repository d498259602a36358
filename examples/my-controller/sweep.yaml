# The example's controller in a campaign, beside the default: ramp slopes x integrator pole.
#   phalanx sweep examples/my-controller/sweep.yaml --out runs/pi --plots
base: scenario.yaml
methods: [pi-formation, resilient]
duration_s: 10
grid:
  attacks.*.signal.slope: [[0.1, 0.2], [0.5, 1.0]]
  controller.params.integral_pole: [-0.3, -0.6, -1.2]
