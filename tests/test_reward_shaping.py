"""Training reward options: a potential-based progress term and scaled terminal rewards."""

import gymnasium as gym
import numpy as np
import pytest

import crowd_sim  # noqa: F401  (registers the ids)
from crowd_sim.config import CrowdNavConfig
from sb3_crowd.baselines import ORCAPolicy
from sb3_crowd.evaluation import evaluate

ENV = "CrowdNav/CircleCrossing-v0"


def _episode(case, **kwargs):
    """(rewards, paper rewards, distances to the goal from the start to the end, last event)."""
    env = gym.make(ENV, action_type="velocity", **kwargs)
    obs, _ = env.reset(options={"split": "test", "case": case})
    policy = ORCAPolicy(safety_space=0.15)
    base = env.unwrapped
    dist = [float(np.hypot(*(base.world.robot_pos[0] - base.world.robot_goal[0])))]
    rewards, paper = [], []
    while True:
        obs, r, term, trunc, info = env.step(policy.predict(obs)[0])
        rewards.append(r)
        paper.append(info["paper_reward"])
        dist.append(float(np.hypot(*(base.world.robot_pos[0] - base.world.robot_goal[0]))))
        if term or trunc:
            return np.array(rewards), np.array(paper), np.array(dist), info["event"]


def test_off_by_default_the_reward_is_the_papers():
    rewards, paper, _, _ = _episode(0)
    np.testing.assert_array_equal(rewards, paper)


def test_the_progress_term_telescopes_with_gamma_one():
    plain, _, _, _ = _episode(2)
    rewards, paper, dist, _ = _episode(2, progress_reward_factor=0.5)
    np.testing.assert_array_equal(paper, plain)  # same episode, same paper reward
    # sum of w (Phi(s') - Phi(s)) with Phi = -distance: w (d_start - d_end)
    assert (rewards - paper).sum() == pytest.approx(0.5 * (dist[0] - dist[-1]), abs=1e-9)
    np.testing.assert_allclose(rewards - paper, 0.5 * (dist[:-1] - dist[1:]), atol=1e-12)


def test_discounted_potential_and_terminal_scale():
    rewards, paper, dist, event = _episode(
        2, progress_reward_factor=1.0, progress_discount=0.9, terminal_reward_scale=4.0
    )
    assert event == "success" and paper[-1] == 1.0
    scaled = paper.copy()
    scaled[-1] *= 4.0
    np.testing.assert_allclose(rewards, scaled + dist[:-1] - 0.9 * dist[1:], atol=1e-12)


def test_evaluation_reports_the_papers_reward_under_a_shaped_env():
    kw = dict(action_type="velocity")
    plain = evaluate(ORCAPolicy(), ENV, 8, progress=False, **kw)
    shaped = evaluate(
        ORCAPolicy(), ENV, 8, progress=False, progress_reward_factor=1.0, terminal_reward_scale=10.0, **kw
    )
    assert shaped["reward"] == plain["reward"]
    assert shaped["success_rate"] == plain["success_rate"]


def test_vector_env_carries_the_papers_reward():
    venv = gym.make_vec(ENV, num_envs=3, vectorization_mode="vector_entry_point", progress_reward_factor=1.0)
    venv.reset(seed=0)
    _, reward, _, _, info = venv.step(np.full(3, 25))  # full speed towards +y, the goal side
    assert info["_paper_reward"].all() and not np.array_equal(reward, info["paper_reward"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(progress_discount=0.0), r"progress_discount must be in \(0, 1\]"),
        (dict(progress_discount=1.5), r"progress_discount must be in \(0, 1\]"),
        (dict(progress_reward_factor=-1.0), "progress_reward_factor must be >= 0"),
        (dict(terminal_reward_scale=-2.0), "terminal_reward_scale must be >= 0"),
    ],
)
def test_bad_options_are_one_clear_line(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CrowdNavConfig(**kwargs)


def test_multi_robot_env_refuses_shaping():
    from crowd_sim.multi_agent import parallel_env

    with pytest.raises(ValueError, match="the multi-robot env has the paper's reward only"):
        parallel_env(n_robots=2, progress_reward_factor=1.0).reset(seed=0)
