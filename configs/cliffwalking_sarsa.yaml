# Sutton & Barto's cliff walking (Example 6.6) from Gymnasium: SARSA with ε = 0.1, α = 0.5,
# γ = 1, 500 episodes, one at a time (the sequential algorithm). --set
# trainer.name=q_learning runs Q-learning, whose greedy path runs along the cliff (return
# -13) while its online return is lower than SARSA's (gymnasium extra).
seed: 0
world:
  kind: gymnasium
  id: CliffWalking-v1
  discount: 1.0
expert:
  policy: optimal
  n_demos: 20
  max_length: 100
trainer:
  name: sarsa
  epsilon: 0.1
  alpha: 0.5
  n_episodes: 500
  max_episode_steps: 10000
  n_parallel: 1
evaluation:
  n_episodes: 200
  max_length: 100
logging:
  checkpoint_every: 50
