# Rust (1987)'s bus-engine replacement model estimated by maximum likelihood (NFXP): a panel
# of 100 buses × 120 months simulated from his group-4 estimates (θ₁ = 2.293, RC = 10.075,
# p = (0.3919, 0.5953, 0.0128), β = 0.9999), the mileage increments estimated from it (the
# first stage), θ by Newton's method on the log-likelihood through the soft fixed point (the
# second stage), standard errors by four methods, and the replacement demand as RC changes.
# With --set data.path=PANEL.csv (columns bus, month, mileage_bin, replaced) the same config
# estimates from real data.
seed: 0
world:
  kind: bus_engine
  n_bins: 90
  theta_1: 2.293
  replacement_cost: 10.075
  increments: [0.3919, 0.5953, 0.0128]
  discount: 0.9999
expert:
  policy: soft       # the data-generating choice probabilities: logit, shocks of scale 1
  temperature: 1.0
data:
  simulate: true
  n_units: 100
  n_periods: 120
  unit: bus
  time: month
  state: mileage_bin
  action: replaced
  transitions: structured   # the world's first stage: pooled mileage increments
reward:
  model: linear      # r(x, a) = θ₁·φ₁ + RC·φ₂: −0.001·θ₁·x to keep, −RC to replace
trainer:
  name: mle
  optimizer: newton
  max_steps: 50
  tol: 1.0e-8
inference:
  methods: [hessian, bhhh, sandwich, cluster]
  level: 0.95
counterfactuals:
  parameter: RC
  scale: [0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0]
  action: 1          # replace: the replacement demand curve
evaluation:
  n_episodes: 200
  max_length: 120
logging:
  checkpoint_every: 10
  histogram_every: 0
