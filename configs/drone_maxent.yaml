# MaxEnt on the drone-delivery world: a linear reward with a bias over the five drone
# features; the expert is policy iteration's optimal policy. The learner plans with
# discount 0.98 (soft values of the shortest path diverge when a reward pays for wandering).
seed: 0
world:
  kind: drone
expert:
  policy: optimal
  n_demos: 500
  max_length: 400
learner:
  discount: 0.98
reward:
  model: linear
  bias: true
trainer:
  name: maxent
  temperature: 1.0
  optimizer: adam
  lr: 0.05
  max_steps: 200
  tol: 0.001  # not reachable with five features (the gap stays near 0.36): the budget ends the run
evaluation:
  n_episodes: 2000
  max_length: 200
logging:
  checkpoint_every: 25
