"""Double DQN: the TD target on a tabular MDP with known Q-values, train() uses it, save/load round-trips."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from torch.nn import functional as F

from hctrl_sumo.agents.ddqn import DoubleDQN, DuelingDQNPolicy, DuelingHead, double_dqn_targets

N_STATES, N_ACTIONS, GAMMA = 4, 3, 0.9

# Q-tables [state, action] loaded into linear (one-hot input) networks. Next states 0 and 2 have
# different online/target argmaxes; next states 1 and 3 share theirs.
Q_ONLINE = np.array([[1.0, 5.0, 2.0], [3.0, 0.0, 1.0], [0.0, 1.0, 4.0], [2.0, 6.0, 1.0]], dtype=np.float32)
Q_TARGET = np.array([[4.0, 2.0, 3.0], [7.0, 1.0, 2.0], [5.0, 0.5, 1.0], [0.0, 3.0, -1.0]], dtype=np.float32)
# (state, action, reward, next_state, terminated)
TRANSITIONS = [(0, 0, 1.0, 0, False), (1, 1, -1.0, 1, False), (2, 2, 0.5, 2, False), (3, 0, 2.0, 3, False),
               (0, 2, 1.0, 2, True), (3, 1, 0.0, 0, False)]


class TabularMDP(gym.Env):
    """One-hot states; the dynamics are irrelevant here, only the spaces and the replay buffer matter."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(N_STATES,), dtype=np.float32)
    action_space = gym.spaces.Discrete(N_ACTIONS)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._s = 0
        return one_hot(0), {}

    def step(self, action):
        self._s = (self._s + 1) % N_STATES
        return one_hot(self._s), float(action == 1), self._s == 0, False, {}


def one_hot(s: int) -> np.ndarray:
    v = np.zeros(N_STATES, dtype=np.float32)
    v[s] = 1.0
    return v


def tabular_model(cls, n_steps: int = 1):
    model = cls("MlpPolicy", TabularMDP(), policy_kwargs={"net_arch": []}, learning_starts=0, gamma=GAMMA,
                buffer_size=100, n_steps=n_steps, seed=0, device="cpu")
    for net, table in ((model.q_net, Q_ONLINE), (model.q_net_target, Q_TARGET)):
        linear = net.q_net[0]
        with th.no_grad():
            linear.weight.copy_(th.as_tensor(table.T))
            linear.bias.zero_()
    for s, a, r, s2, done in TRANSITIONS:
        model.replay_buffer.add(one_hot(s)[None], one_hot(s2)[None], np.array([[a]]), np.array([r]),
                                np.array([done]), [{}])
    return model


def hand_targets(double: bool) -> np.ndarray:
    out = []
    for _, _, r, s2, done in TRANSITIONS:
        if double:
            value = Q_TARGET[s2, np.argmax(Q_ONLINE[s2])]
        else:
            value = Q_TARGET[s2].max()
        out.append(r + (0.0 if done else GAMMA * value))
    return np.array(out, dtype=np.float32)


def test_target_differs_from_vanilla_exactly_where_argmaxes_differ():
    obs2 = th.as_tensor(np.stack([one_hot(t[3]) for t in TRANSITIONS]))
    rewards = th.tensor([[t[2]] for t in TRANSITIONS])
    dones = th.tensor([[float(t[4])] for t in TRANSITIONS])
    target = double_dqn_targets(obs2 @ th.as_tensor(Q_ONLINE), obs2 @ th.as_tensor(Q_TARGET), rewards, dones, GAMMA)
    target = target.numpy().ravel()
    np.testing.assert_allclose(target, hand_targets(double=True), rtol=0, atol=1e-6)
    # Hand values: state 0: online picks a=1 -> 2.0 (vanilla 4.0); state 2: a=2 -> 1.0 (vanilla 5.0)
    np.testing.assert_allclose(target[:4], [1 + 0.9 * 2.0, -1 + 0.9 * 7.0, 0.5 + 0.9 * 1.0, 2 + 0.9 * 3.0], atol=1e-6)
    vanilla = hand_targets(double=False)
    differs = ~np.isclose(target, vanilla)
    argmax_differs = np.array([np.argmax(Q_ONLINE[s2]) != np.argmax(Q_TARGET[s2]) and not done
                               for _, _, _, s2, done in TRANSITIONS])
    assert differs.tolist() == argmax_differs.tolist() == [True, False, True, False, False, True]


@pytest.mark.parametrize("n_steps", [1, 3])
@pytest.mark.parametrize("cls", [DoubleDQN, DQN])
def test_train_loss_uses_the_right_target(cls, n_steps):
    model = tabular_model(cls, n_steps)
    model._setup_learn(total_timesteps=1)  # creates the logger train() records into
    np.random.seed(123)
    batch = model.replay_buffer.sample(64)
    discounts = batch.discounts if batch.discounts is not None else GAMMA
    q_online_next = model.q_net(batch.next_observations).detach()
    q_target_next = model.q_net_target(batch.next_observations).detach()
    if cls is DoubleDQN:
        target = double_dqn_targets(q_online_next, q_target_next, batch.rewards, batch.dones, discounts)
    else:
        target = batch.rewards + (1 - batch.dones) * discounts * q_target_next.max(dim=1, keepdim=True).values
    current = th.gather(model.q_net(batch.observations).detach(), 1, batch.actions.long())
    expected = F.smooth_l1_loss(current, target).item()

    np.random.seed(123)  # the same minibatch inside train()
    model.train(gradient_steps=1, batch_size=64)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected, rel=1e-6)
    assert model._n_updates == 1
    # the two algorithms really disagree on this batch (so the check above can tell them apart)
    vanilla = batch.rewards + (1 - batch.dones) * discounts * q_target_next.max(dim=1, keepdim=True).values
    double = double_dqn_targets(q_online_next, q_target_next, batch.rewards, batch.dones, discounts)
    assert F.smooth_l1_loss(current, vanilla).item() != pytest.approx(F.smooth_l1_loss(current, double).item())


def test_save_load_round_trip(tmp_path):
    model = DoubleDQN("MlpPolicy", TabularMDP(), learning_starts=10, buffer_size=500, seed=1, device="cpu",
                      policy_kwargs={"net_arch": [16, 16]})
    model.learn(60)
    model.save(tmp_path / "m.zip")
    loaded = DoubleDQN.load(tmp_path / "m.zip", env=TabularMDP(), device="cpu")
    assert type(loaded) is DoubleDQN
    obs = np.eye(N_STATES, dtype=np.float32)
    with th.no_grad():
        np.testing.assert_array_equal(model.q_net(th.as_tensor(obs)).numpy(), loaded.q_net(th.as_tensor(obs)).numpy())
    assert loaded.num_timesteps == 60
    assert loaded.policy_kwargs["net_arch"] == [16, 16]
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == 100 and loaded._n_updates > 0


def test_dueling_head_is_value_plus_centred_advantages():
    head = DuelingHead(N_STATES, N_ACTIONS, [8, 8], th.nn.ReLU)
    x = th.as_tensor(np.eye(N_STATES, dtype=np.float32))
    with th.no_grad():
        q = head(x)
        h = head.body(x)
        v, a = head.value(h), head.advantage(h)
    assert q.shape == (N_STATES, N_ACTIONS)
    # the mean over actions of Q is the state value; the differences between actions are the advantages'
    np.testing.assert_allclose(q.mean(dim=1, keepdim=True).numpy(), v.numpy(), atol=1e-6)
    np.testing.assert_allclose((q - q[:, :1]).numpy(), (a - a[:, :1]).numpy(), atol=1e-6)
    # two hidden layers, then the two output layers
    assert [m.out_features for m in head.body if isinstance(m, th.nn.Linear)] == [8, 8]


def test_dueling_policy_trains_saves_and_loads(tmp_path):
    model = DoubleDQN(DuelingDQNPolicy, TabularMDP(), learning_starts=10, buffer_size=500, seed=1, device="cpu",
                      policy_kwargs={"net_arch": [16, 16]})
    assert isinstance(model.q_net.q_net, DuelingHead) and isinstance(model.q_net_target.q_net, DuelingHead)
    assert model.q_net.q_net is not model.q_net_target.q_net
    model.learn(60)
    assert model._n_updates > 0
    model.save(tmp_path / "m.zip")
    loaded = DoubleDQN.load(tmp_path / "m.zip", device="cpu")
    assert isinstance(loaded.q_net.q_net, DuelingHead)
    obs = np.eye(N_STATES, dtype=np.float32)
    with th.no_grad():
        np.testing.assert_array_equal(model.q_net(th.as_tensor(obs)).numpy(), loaded.q_net(th.as_tensor(obs)).numpy())


def test_n_step_model_loads_quietly_with_its_n_step_buffer(tmp_path):
    from stable_baselines3.common.buffers import NStepReplayBuffer

    model = DoubleDQN("MlpPolicy", TabularMDP(), learning_starts=10, buffer_size=500, seed=1, device="cpu",
                      n_steps=3, gamma=GAMMA, policy_kwargs={"net_arch": [8]})
    model.learn(30)
    model.save(tmp_path / "m.zip")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 warns that n_steps is ignored; it is not: the buffer is restored
        loaded = DoubleDQN.load(tmp_path / "m.zip", env=TabularMDP(), device="cpu")
    loaded.learn(20, reset_num_timesteps=False)
    assert isinstance(loaded.replay_buffer, NStepReplayBuffer)
    assert (loaded.replay_buffer.n_steps, loaded.replay_buffer.gamma) == (3, GAMMA)
