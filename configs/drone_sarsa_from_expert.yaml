# "SARSA from expert" (the drone study's section 4.2.1): Q starts at -40, a lower bound on
# every Q at γ = 0.75 (a crash costs 10, and 10/(1 − 0.75) = 40), and at 0, an upper bound,
# on every (state, action) of N = 100 expert trajectories; then SARSA with ε = 0.01,
# γ = 0.75, α = 0.25, 1,000 episodes of at most 500 steps. 125 demonstrations: 100 for the
# initialisation, 25 held out.
seed: 0
world:
  kind: drone
expert:
  policy: optimal
  n_demos: 125
  max_length: 400
  validation_fraction: 0.2
learner:
  discount: 0.75
trainer:
  name: sarsa
  epsilon: 0.01
  alpha: 0.25
  n_episodes: 1000
  max_episode_steps: 500
  n_parallel: 64
  q_init: -40.0
  expert_q: 0.0
evaluation:
  n_episodes: 2000
  max_length: 200
logging:
  checkpoint_every: 4
