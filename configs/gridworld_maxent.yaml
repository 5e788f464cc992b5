# MaxEnt IRL with a tabular reward on a slippery 6x6 gridworld with walls.
# python train.py configs/gridworld_maxent.yaml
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
  goal_reward: 1.0
  discount: 0.9
expert:
  policy: soft
  temperature: 0.02
  n_demos: 200
  max_length: 60
features:
  kind: one_hot
reward:
  model: linear
trainer:
  name: maxent
  optimizer: adam
  lr: 0.1
  max_steps: 300
  tol: 0.02  # the gap 160 sampled demonstrations let it reach in 300 steps (docs/algorithms/maxent.md)
evaluation:
  n_episodes: 1000
  max_length: 100
  temperature: 0.02
logging:
  checkpoint_every: 25
  image_every: 100
