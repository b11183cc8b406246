# The shipped run spec (models/run.toml over hctrl_sumo/agents/default_run.toml) in rl-zoo3's format:
#
#   python -m rl_zoo3.train --algo dqn --env hctrl/Roundabout-v0 --gym-packages hctrl_sumo.envs \
#       -conf hyperparams/dqn.yml --eval-freq 5000 --eval-episodes 10 --seed 0
#
# The zoo's evaluation env is the training env's, on the training split, as `hctrl train`'s evaluations are: the
# zoo's best_model.zip is then chosen there, and the test split is left for reporting.
#
# The zoo trains SB3's plain DQN (its --algo choices are fixed): the same dueling network, n-step returns and
# schedule as `hctrl train --spec models/run.toml`, but the TD target bootstraps from max_a Q_target(s', a)
# instead of Double DQN's Q_target(s', argmax_a Q_online(s', a)). `hctrl train` is the run that trained the
# shipped models (models/README.md); tests/test_train.py keeps this file equal to models/run.toml.
hctrl/Roundabout-v0: &shipped
  n_timesteps: 70000
  policy: hctrl_sumo.agents.ddqn.DuelingDQNPolicy
  policy_kwargs: "dict(net_arch=[256, 256])"
  learning_rate: 0.0005
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 64
  gamma: 0.9
  train_freq: 2
  gradient_steps: 1
  n_steps: 3
  target_update_interval: 500
  exploration_fraction: 0.4
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  max_grad_norm: 10.0

hctrl/Intersection-v0: *shipped
