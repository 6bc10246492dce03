"""gymnasium environments and the batched SB3 VecEnv."""

import numpy as np
from gymnasium.utils.env_checker import check_env

from acrl_sim.envs import AugmentedRegionsEnv, PlainRegionsEnv, RegionsVecEnv
from acrl_sim.world import TaskConfig, World


def test_gymnasium_env_checker_passes():
    check_env(AugmentedRegionsEnv(), skip_render_check=True)
    check_env(PlainRegionsEnv(), skip_render_check=True)


def test_augmented_env_reward_lambda_and_truncation():
    env = AugmentedRegionsEnv()
    obs, _ = env.reset(seed=4)
    lam = env.lambdas.copy()
    assert obs.shape == (4,) and np.all(lam >= 0) and np.all(lam <= 10)
    np.testing.assert_allclose(obs[2:], lam / 10.0, rtol=1e-6)
    world = World()
    for t in range(40):
        before = env.state.copy()
        obs, reward, term, trunc, info = env.step(np.array([0.3, -0.4], dtype=np.float32))
        expected_state = world.step(before, [0.3, -0.4])
        np.testing.assert_allclose(env.state, expected_state)
        r = world.constraint_rewards(expected_state)
        assert reward == np.float64(world.lagrangian_rewards(r, lam))
        assert not term and trunc == (t == 39)
    np.testing.assert_allclose(env.lambdas, lam)  # held for the episode


def test_vecenv_steps_all_agents_and_auto_resets():
    venv = RegionsVecEnv(8, augmented=True, seed=1)
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (8, 4)
    world = World()
    for t in range(40):
        s0, lam = venv.states.copy(), venv.lambdas.copy()
        a = np.tile([1.0, 0.0], (8, 1))
        obs, rew, done, infos = venv.step(a)
        s1 = world.step(s0, a)
        np.testing.assert_allclose(
            rew, world.lagrangian_rewards(world.constraint_rewards(s1), lam), rtol=1e-6
        )
        if t < 39:
            assert not done.any()
            np.testing.assert_allclose(venv.states, s1)
    assert done.all() and all("terminal_observation" in i for i in infos)
    np.testing.assert_allclose(infos[0]["terminal_observation"][:2], s1[0] / 10.0, rtol=1e-6)
    assert np.all(venv.t == 0)


def test_vecenv_is_seeded():
    def run(seed):
        v = RegionsVecEnv(4, TaskConfig(), augmented=False, seed=0)
        v.seed(seed)
        return v.reset()

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_sb3_sac_trains_on_the_vecenv():
    from stable_baselines3 import SAC

    from gail_trainer.expert.train_expert import quiet_logger

    venv = RegionsVecEnv(16, augmented=True, seed=0)
    model = SAC(
        "MlpPolicy",
        venv,
        learning_starts=64,
        batch_size=64,
        seed=0,
        policy_kwargs={"net_arch": [32, 32]},
    )
    model.set_logger(quiet_logger())  # no empty /tmp/SB3-* folder
    model.learn(320)
    assert model.num_timesteps == 320 and model.replay_buffer.size() == 320 // 16
