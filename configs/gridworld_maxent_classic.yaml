# The lecture's MaxEnt: greedy policy by value iteration, its visitation frequencies, and
# plain gradient ascent theta <- theta + lr (f~ - sum_s D_s f_s).
seed: 0
world:
  kind: gridworld
  layout:
    - "S....."
    - ".##..."
    - "...#.."
    - ".#...."
    - "...##."
    - "#....G"
  slip: 0.1
  step_cost: 0.05
  discount: 0.9
expert:
  policy: optimal
  n_demos: 200
  max_length: 60
features:
  kind: one_hot
trainer:
  name: maxent
  planner: value_iteration
  optimizer: sgd
  lr: 0.5
  max_steps: 200
  tol: 0.03  # the classic mode's plateau with these demonstrations (docs/algorithms/maxent.md)
evaluation:
  temperature: 0.1
