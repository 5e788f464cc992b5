# Deep MaxEnt (Wulfmeier et al. 2015) on a 32x32 objectworld: an MLP on the continuous
# distance features (scaled to [0, 1]); 64 demonstrations of 8 decisions; the learner uses
# horizon 8, the length of the demonstrations.
seed: 0
world:
  kind: objectworld
  grid_size: 32
  discrete: false
learner:
  horizon: 8
expert:
  policy: soft
  temperature: 1.0
  n_demos: 64
  max_length: 8
features:
  kind: continuous
  normalize: true
reward:
  model: mlp
  hidden_sizes: [32, 32]
trainer:
  name: maxent
  optimizer: adam
  lr: 0.01
  l2: 0.0001
  max_steps: 500
  tol: 0.001  # the deep model's gap wanders at 0.04-0.07 with 51 demonstrations: the budget ends the run
logging:
  checkpoint_every: 50
  image_every: 250
