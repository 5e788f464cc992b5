# MaxEnt on Gymnasium's slippery FrozenLake 4x4 (needs the gymnasium extra).
seed: 0
world:
  kind: gymnasium
  id: FrozenLake-v1
  kwargs:
    map_name: 4x4
    is_slippery: true
  discount: 0.95
expert:
  policy: soft
  temperature: 0.05
  n_demos: 300
  max_length: 100
features:
  kind: state_action_one_hot
trainer:
  name: maxent
  optimizer: adam
  lr: 0.1
  max_steps: 300
  tol: 0.07  # holes and sampling leave a gap of 0.05-0.07 (docs/algorithms/maxent.md)
evaluation:
  n_episodes: 2000
  max_length: 100
  temperature: 0.05
