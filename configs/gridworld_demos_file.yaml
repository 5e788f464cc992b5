# MaxEnt from demonstrations stored in a file (configs/data/gridworld_demos.npz, written by
# docs/scripts/make_demo_file.py): the same world as gridworld_maxent.yaml.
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
  demos_file: data/gridworld_demos.npz
  policy: soft
  temperature: 0.02
trainer:
  name: maxent
  lr: 0.1
  max_steps: 300
  tol: 0.02  # the gap 80 sampled demonstrations let it reach in 300 steps (docs/algorithms/maxent.md)
