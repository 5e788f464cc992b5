# SARSA on the drone world with the study's hyper-parameters: ε = 0.1, γ = 0.75, α = 0.25,
# 10,000 episodes of at most 1,000 steps, from uniform random starts. SARSA samples
# transitions and sees the world's cost of each step, never the model. With γ = 0.75 it
# looks about four steps ahead and delivers from few starts; --set learner.discount=1.0
# delivers from all of them (docs/algorithms/model_free.md). The expert's demonstrations
# only serve the evaluation (agreement, held-out NLL).
seed: 0
world:
  kind: drone
expert:
  policy: optimal
  n_demos: 100
  max_length: 400
learner:
  discount: 0.75
trainer:
  name: sarsa
  epsilon: 0.1
  alpha: 0.25
  n_episodes: 10000
  max_episode_steps: 1000
  n_parallel: 64
evaluation:
  n_episodes: 2000
  max_length: 200
logging:
  checkpoint_every: 25
