# The drone study's apprenticeship learner (after Hanawal et al.): a Boltzmann policy on
# Gaussian-kernel features of the most likely successor of each (state, action), with
# waypoints on every second row and column plus the stations, fitted by L1-constrained
# maximum likelihood along B = 0, 1, 2, 4, ..., 65536 and chosen on a 30% hold-out.
# 600 expert trajectories: 500 for the learner, 100 held out for eval/nll_validation.
seed: 0
world:
  kind: drone
expert:
  policy: optimal
  n_demos: 600
  max_length: 400
  validation_fraction: 0.1667
features:
  kind: kernel
  waypoint_every: 2
  encoding: coordinates
trainer:
  name: apprenticeship
  regularizer: constraint
  validation_fraction: 0.3
evaluation:
  n_episodes: 2000
  max_length: 200
logging:
  checkpoint_every: 2
