name: paper-case1
description: >-
  Case 1 of Feng & Hu (Section V): six heterogeneous followers, one leader, ramp FDI attacks on every sensor from t = 0, switching digraphs G1/G2/G3.
notes:
  - "The paper's Fig. 1 is missing; G1 (MATH.md §2) reproduces its μ = 1, λ_m = 0.7262 and, with G2, σ_m = 2.7071."
  - "G3 is the paralysed graph (every link down); its eigenvalue 0 leaves σ_m unchanged."
  - "x_i(0) ~ U(-1, 1) and x̂_i(0) = x_i(0) + U(-0.5, 0.5), drawn with numpy default_rng(2021) (the paper says 'random')."
  - "ŷ^a_i(0) = 0 and ε̂_i(0) = 0 (the paper is silent); ε = 6 so that κ0 = 2 < ε/σ_m."
  - "The printed K0 is used by default; its implied P0 violates the first LMI as written (see the certificate)."
  - "K1, L, M are the printed ones; the resilient method's internal-model gains are designed."
leader_dynamics:
  A0: [[1.0, -3.0], [2.0, -1.0]]
  C0: [[1.0, 0.0], [0.0, -3.0]]
leaders:
  - {id: 0, x0: [1.0, -1.0]}
followers:
  - id: 1
    A: [[1.0, 1.0], [0.0, -1.0]]
    B: [[0.0], [1.0]]
    C: [[1.0, 0.0], [0.0, 1.0]]
    Ah: [[0.0, 1.0], [-1.0, 0.0]]
    Ch: [[1.0, 0.0], [-1.0, 1.0]]
    h0: [0.0, 10.0]
    x0: [0.513896, 0.882764]
    xhat0: [0.606359, 0.701605]
    ya_hat0: [0.0, 0.0]
    eps_hat0: [0.0, 0.0]
    zeta0: [0.2, -0.2]
    gains:
      K1: [[-8.0, -4.0]]
      L: [[2.0, 1.0], [0.0, 1.0]]
      M: [[-1.0, 1.3], [-0.2, 1.0]]
  - id: 2
    A: [[1.0, 1.0], [0.0, -1.5]]
    B: [[0.0], [2.0]]
    C: [[1.0, 0.0], [0.0, 1.0]]
    Ah: [[0.0, 1.0], [-1.0, 0.0]]
    Ch: [[1.0, 0.0], [-1.0, 1.0]]
    h0: [8.660254, 5.0]
    x0: [0.252148, -0.928972]
    xhat0: [0.004275, -0.943959]
    ya_hat0: [0.0, 0.0]
    eps_hat0: [0.0, 0.0]
    zeta0: [-0.1, 0.0]
    gains:
      K1: [[-7.5, -2.75]]
      L: [[2.0, 1.0], [0.0, 0.5]]
      M: [[-1.0, 1.3], [-0.2, 1.0]]
  - id: 3
    A: [[1.0, 1.0], [0.0, -2.0]]
    B: [[0.0], [3.0]]
    C: [[1.0, 0.0], [0.0, 1.0]]
    Ah: [[0.0, 1.0], [-1.0, 0.0]]
    Ch: [[1.0, 0.0], [-1.0, 1.0]]
    h0: [8.660254, -5.0]
    x0: [-0.397466, 0.443902]
    xhat0: [0.032424, 0.852138]
    ya_hat0: [0.0, 0.0]
    eps_hat0: [0.0, 0.0]
    zeta0: [-0.3, 0.4]
    gains:
      K1: [[-8.0, -2.3333]]
      L: [[2.0, 1.0], [0.0, 0.0]]
      M: [[-1.0, 1.3], [-0.2, 1.0]]
  - id: 4
    A: [[1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 2.5, 4.0]]
    B: [[0.0], [0.0], [4.0]]
    C: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    Ah: [[0.0, 1.0], [-1.0, 0.0]]
    Ch: [[1.0, 0.0], [-1.0, 1.0]]
    h0: [0.0, -10.0]
    x0: [-0.830083, -0.459268, 0.943364]
    xhat0: [-1.069933, -0.158747, 1.241642]
    ya_hat0: [0.0, 0.0]
    eps_hat0: [0.0, 0.0]
    zeta0: [0.1, -0.1]
    gains:
      K1: [[-78.75, -26.875, -5.5]]
      L: [[4.9998, 0.9927], [-0.331, 11.0002], [-2.6786, 65.504]]
      M: [[-1.0, 0.3], [-0.2, -1.0]]
  - id: 5
    A: [[1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 3.0, 5.0]]
    B: [[0.0], [0.0], [5.0]]
    C: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    Ah: [[0.0, 1.0], [-1.0, 0.0]]
    Ch: [[1.0, 0.0], [-1.0, 1.0]]
    h0: [-8.660254, -5.0]
    x0: [0.285138, 0.336137, -0.529574]
    xhat0: [-0.192956, -0.034251, -0.90659]
    ya_hat0: [0.0, 0.0]
    eps_hat0: [0.0, 0.0]
    zeta0: [-0.4, 0.3]
    gains:
      K1: [[-96.0, -29.4, -5.2]]
      L: [[4.9997, 0.993], [-0.4036, 12.0003], [-3.6811, 83.0059]]
      M: [[-1.0, 0.3], [-0.2, -1.0]]
  - id: 6
    A: [[1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 3.5, 6.0]]
    B: [[0.0], [0.0], [6.0]]
    C: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    Ah: [[0.0, 1.0], [-1.0, 0.0]]
    Ch: [[1.0, 0.0], [-1.0, 1.0]]
    h0: [-8.660254, 5.0]
    x0: [-0.091825, -0.04531, 0.33385]
    xhat0: [0.208902, -0.124611, -0.051698]
    ya_hat0: [0.0, 0.0]
    eps_hat0: [0.0, 0.0]
    zeta0: [-0.5, 0.5]
    gains:
      K1: [[-115.5, -32.0833, -5.0]]
      L: [[4.9995, 0.9933], [-0.4811, 13.0005], [-4.8797, 102.5079]]
      M: [[-1.0, 0.3], [-0.2, -1.0]]
topologies:
  G1: {connected: true, edges: [[0, 1], [1, 2], [1, 3], [2, 3], [3, 4], [3, 5], [4, 5], [5, 6]]}
  G2: {connected: false, edges: [[0, 1], [1, 2]]}
  G3: {connected: false, edges: []}
schedule:
  # τ_a = 4.0 s / 4 switches = 1 s; disconnected share 0.1 / 3.9 = 0.026 <= π = 0.05
  segments: [[G1, 1.9], [G2, 0.05], [G1, 2.0], [G3, 0.05]]
  repeat: true
attacks:
  - agent: 1
    signal: {kind: ramp, slope: [0.1, 0.2]}
    start_s: 0.0
  - agent: 2
    signal: {kind: ramp, slope: [0.2, 0.4]}
    start_s: 0.0
  - agent: 3
    signal: {kind: ramp, slope: [0.3, 0.6]}
    start_s: 0.0
  - agent: 4
    signal: {kind: ramp, slope: [0.4, 0.8]}
    start_s: 0.0
  - agent: 5
    signal: {kind: ramp, slope: [0.5, 1.0]}
    start_s: 0.0
  - agent: 6
    signal: {kind: ramp, slope: [0.6, 1.2]}
    start_s: 0.0
controller:
  method: resilient
  K0: [[0.0339, 0.0524], [-0.0175, -0.1517]]
  K0_design: {kappa0: 2.0, R0: [[1.0, 0.0], [0.0, 1.0]], Q0: [[4.0, 0.0], [0.0, 4.0]], epsilon: 6.0}
  internal_model_degree: 1
  theta0: 1.0
timing: {dt: 0.001, duration_s: 20.0, sample_s: 0.01}
