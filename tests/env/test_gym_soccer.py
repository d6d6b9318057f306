"""Code written for gym-soccer runs on hfojax with only Gymnasium's own changes: its flat
actions, `info['status']`, and each id's reward against its namesake's reward code.

The namesakes' `_get_reward` methods are transcribed below with their own lines (the lines
both share written once); what HFO gave them (`self.env.getState()`, `self.status`,
`self.env.playerOnBall().unum`) is passed in: the step's observation, its `info['status']`,
and the ball holder as hfojax reads it.
"""

import math

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import hfojax  # noqa: E402,F401  (registers the ids)
from hfojax.env.features import BALL_PROXIMITY, GOAL_PROXIMITY, KICKABLE  # noqa: E402
from hfojax.env.params import make_params  # noqa: E402
from hfojax.env.referee import OUTCOME_NAMES  # noqa: E402
from hfojax.env.wrappers.gymnasium import SoccerEnv  # noqa: E402

UNUM = 11  # our agent's uniform number; HFO's playerOnBall().unum is -1 while nobody holds it
STATUSES = set(OUTCOME_NAMES.values())


class GymSoccer:
    """openai/gym-soccer at dff241967ae0c1ea719d889cf9d88a37608944a2,
    gym_soccer/envs/soccer_env.py, `SoccerEnv._get_reward` (hfojax/Soccer-v0)."""

    def reset(self):
        pass

    def reward(self, current_state, status, player_on_ball):
        """ Reward is given for scoring a goal. """
        if status == 'GOAL':
            return 1
        else:
            return 0


class GymSoccerEmptyGoal:
    """openai/gym-soccer at dff241967ae0c1ea719d889cf9d88a37608944a2,
    gym_soccer/envs/soccer_empty_goal.py, `SoccerEmptyGoalEnv._get_reward` and `_reset`
    (hfojax/SoccerEmptyGoal-v0)."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.old_ball_prox = 0
        self.old_kickable = 0
        self.old_ball_dist_goal = 0
        self.got_kickable_reward = False
        self.first_step = True

    def deltas(self, current_state):
        """The lines both namesakes share: proximities, kickable, the law of cosines, and the
        differences from the last step (None on an episode's first)."""
        ball_proximity = current_state[53]
        goal_proximity = current_state[15]
        ball_dist = 1.0 - ball_proximity
        goal_dist = 1.0 - goal_proximity
        kickable = current_state[12]
        ball_ang_sin_rad = current_state[51]
        ball_ang_cos_rad = current_state[52]
        ball_ang_rad = math.acos(ball_ang_cos_rad)
        if ball_ang_sin_rad < 0:
            ball_ang_rad *= -1.
        goal_ang_sin_rad = current_state[13]
        goal_ang_cos_rad = current_state[14]
        goal_ang_rad = math.acos(goal_ang_cos_rad)
        if goal_ang_sin_rad < 0:
            goal_ang_rad *= -1.
        alpha = max(ball_ang_rad, goal_ang_rad) - min(ball_ang_rad, goal_ang_rad)
        ball_dist_goal = math.sqrt(ball_dist*ball_dist + goal_dist*goal_dist -
                                   2.*ball_dist*goal_dist*math.cos(alpha))
        # Compute the difference in ball proximity from the last step
        deltas = None
        if not self.first_step:
            ball_prox_delta = ball_proximity - self.old_ball_prox
            kickable_delta = kickable - self.old_kickable
            ball_dist_goal_delta = ball_dist_goal - self.old_ball_dist_goal
            deltas = ball_prox_delta, kickable_delta, ball_dist_goal_delta
        self.old_ball_prox = ball_proximity
        self.old_kickable = kickable
        self.old_ball_dist_goal = ball_dist_goal
        return deltas

    def reward(self, current_state, status, player_on_ball):
        deltas = self.deltas(current_state)
        reward = 0
        if not self.first_step:
            ball_prox_delta, kickable_delta, ball_dist_goal_delta = deltas
            # Reward the agent for moving towards the ball
            reward += ball_prox_delta
            if kickable_delta > 0 and not self.got_kickable_reward:
                reward += 1.
                self.got_kickable_reward = True
            # Reward the agent for kicking towards the goal
            reward += 0.6 * -ball_dist_goal_delta
            # Reward the agent for scoring
            if status == 'GOAL':
                reward += 5.0
        self.first_step = False
        return reward


class GymSoccerScoreGoal(GymSoccerEmptyGoal):
    """cycraig/gym-soccer at a65f514290b0bdd58ba0d9b542316bc9d55bba14,
    gym_soccer/envs/soccer_score_goal.py, `SoccerScoreGoalEnv._get_reward` and its three
    helpers, `_reset` inherited from SoccerEmptyGoalEnv (hfojax/SoccerScoreGoal-v0)."""

    unum = UNUM

    def reward(self, current_state, status, player_on_ball):
        self.player_on_ball = player_on_ball
        deltas = self.deltas(current_state)
        reward = 0
        if not self.first_step:
            ball_prox_delta, kickable_delta, ball_dist_goal_delta = deltas
            mtb = self.__move_to_ball_reward(kickable_delta, ball_prox_delta)
            ktg = 3. * self.__kick_to_goal_reward(ball_dist_goal_delta)
            eot = self.__EOT_reward(status)
            reward = mtb + ktg + eot
        self.first_step = False
        return reward

    def __move_to_ball_reward(self, kickable_delta, ball_prox_delta):
        reward = 0.
        if self.player_on_ball < 0 or self.player_on_ball == self.unum:
            reward += ball_prox_delta
        if kickable_delta >= 1 and not self.got_kickable_reward:
            reward += 1.
            self.got_kickable_reward = True
        return reward

    def __kick_to_goal_reward(self, ball_dist_goal_delta):
        if self.player_on_ball == self.unum:
            return -ball_dist_goal_delta
        elif self.got_kickable_reward == True:  # noqa: E712  (as written there)
            return 0.2 * -ball_dist_goal_delta
        return 0.

    def __EOT_reward(self, status):
        if status == 'GOAL':
            return 5.
        return 0.


NAMESAKES = {"hfojax/Soccer-v0": GymSoccer, "hfojax/SoccerEmptyGoal-v0": GymSoccerEmptyGoal,
             "hfojax/SoccerScoreGoal-v0": GymSoccerScoreGoal}
IDS = tuple(NAMESAKES)
PARAMS = make_params()
# HFO's ball holder in 1v0 as hfojax reads it (`hfojax.env.rewards`): the agent, once the ball
# has been within its kickable area this episode (EnvState.touched); from feature 53.
HOLD_DIST = PARAMS.kickable_area


def holds(obs) -> bool:
    return (1.0 - float(obs[BALL_PROXIMITY])) / 2.0 * PARAMS.feature_max_dist < HOLD_DIST


def pad_action(act, act_param):
    """cycraig/MP-DQN at eec13eb, run_soccer_pdqn.py, `pad_action`: 7 numbers."""
    action = np.zeros((7,))
    action[0] = act
    if act == 0:
        action[[1, 2]] = act_param
    elif act == 1:
        action[3] = act_param
    elif act == 2:
        action[[4, 5]] = act_param
    return action


def scripted(obs, rng):
    """Go to the ball, kick at the goal centre (`hfojax.env.scripted`), as a pad_action."""
    ball = math.degrees(math.atan2(obs[BALL_PROXIMITY - 2], obs[BALL_PROXIMITY - 1]))
    goal = math.degrees(math.atan2(obs[GOAL_PROXIMITY - 2], obs[GOAL_PROXIMITY - 1]))
    if obs[KICKABLE] > 0:
        return pad_action(2, [100.0, goal])
    return pad_action(1, ball) if abs(ball) > 10.0 else pad_action(0, [100.0, 0.0])


def uniform(obs, rng):
    """A uniformly random kind and parameters within gym-soccer's bounds."""
    act = int(rng.integers(3))
    return pad_action(act, rng.uniform(-180.0, 180.0) if act == 1 else
                      [rng.uniform(0.0, 100.0), rng.uniform(-180.0, 180.0)])


POLICIES = {"scripted": scripted, "random": uniform}


def _single_episodes(env_id, policy, episodes, seed):
    """(env reward, namesake's reward, status) of every step of `episodes` episodes."""
    env, ref, rng = gymnasium.make(env_id), NAMESAKES[env_id](), np.random.default_rng(seed)
    rows = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        ref.reset()
        held, done = False, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs, rng))
            done = terminated or truncated
            held = held or holds(obs)
            rows.append((reward, ref.reward(obs, info["status"], UNUM if held else -1),
                         info["status"]))
    return rows


def _check(rows, policy):
    got, want, status = (np.array(x) for x in zip(*rows))
    # hfojax computes the namesakes' distances from positions; their code takes them from the
    # float32 features, where math.acos of a cosine within 1e-7 of +-1 (the agent facing the
    # ball or the goal) is off by up to 4.5e-4 rad: a few 1e-5 of reward per step, rarely more
    np.testing.assert_allclose(got, want, rtol=0, atol=5e-4)
    assert np.mean(np.abs(got - want)) < 2e-6
    ends = set(status[status != "IN_GAME"])
    assert ends <= STATUSES and ends >= ({"GOAL"} if policy == "scripted" else {"OUT_OF_TIME"})


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("env_id", IDS)
def test_each_id_pays_its_namesakes_reward_step_for_step(env_id, policy):
    _check(_single_episodes(env_id, POLICIES[policy], 12, seed=100), policy)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("env_id", IDS)
def test_the_vector_env_pays_the_namesakes_reward_per_episode(env_id, policy):
    n, rng = 6, np.random.default_rng(7)
    envs = gymnasium.make_vec(env_id, num_envs=n)
    refs = [NAMESAKES[env_id]() for _ in range(n)]
    held = np.zeros(n, bool)
    obs, _ = envs.reset(seed=7)
    rows = []
    for _ in range(250):
        actions = np.stack([POLICIES[policy](o, rng) for o in obs])
        obs, reward, terminated, truncated, info = envs.step(actions)
        done = terminated | truncated
        last = np.where(done[:, None], info["final_obs"], obs)  # the observation the step reached
        for i in range(n):
            held[i] = held[i] or holds(last[i])
            rows.append((reward[i], refs[i].reward(last[i], info["status"][i],
                                                   UNUM if held[i] else -1), info["status"][i]))
            if done[i]:
                refs[i].reset()
                held[i] = False
    _check(rows, policy)


@pytest.mark.parametrize("env_id", IDS)
def test_a_gym_soccer_loop_runs_single(env_id):
    """MP-DQN's loop (run_soccer_pdqn.py) with Gymnasium's reset and step: flat actions,
    `done = terminated or truncated`, `info['status']`."""
    env, rng = gymnasium.make(env_id), np.random.default_rng(0)
    goals = 0
    for episode in range(3):
        state, _ = env.reset(seed=episode)
        state = np.array(state, dtype=np.float32, copy=False)
        state *= 1.0  # writable
        info = {'status': "NOT_SET"}
        terminal, t = False, 0
        while not terminal:
            state, reward, terminated, truncated, info = env.step(scripted(state, rng))
            terminal = terminated or truncated
            assert info["status"] in STATUSES and (info["status"] != "IN_GAME") == terminal
            t += 1
        goals += info['status'] == 'GOAL'
        assert 0 < t <= PARAMS.frames_per_trial + 1
    assert goals >= 1


@pytest.mark.parametrize("env_id", IDS)
def test_a_gym_soccer_loop_runs_vector(env_id):
    envs, rng = gymnasium.make_vec(env_id, num_envs=6), np.random.default_rng(0)
    obs, _ = envs.reset(seed=0)
    ended = 0
    for _ in range(120):
        obs *= 1.0  # writable
        actions = np.stack([uniform(o, rng) for o in obs])  # (6, 7) as pad_action builds them
        obs, reward, terminated, truncated, info = envs.step(actions)
        done = terminated | truncated
        assert set(info["status"]) <= STATUSES
        np.testing.assert_array_equal(info["status"] != "IN_GAME", done)
        ended += done.sum()
    assert ended >= 6  # the untouched limit ends a random episode by its 101st step


def test_the_authors_six_number_action_and_a_list_are_read_by_index():
    """saeidtafazzol/curious_explorer at 22aa124, main.py, `suit_action`: 6 numbers; a
    list of numbers reads the same; extra entries are ignored."""
    env = gymnasium.make("hfojax/Soccer-v0")
    outs = []
    for action in (np.array([1, 0, 0, 45.0, 0, 0]), [1, 0, 0, 45.0, 0, 0], [1, 5, 5, 45.0, 5, 5, 9, 9],
                   (1, [0.0, 0.0], [45.0], [0.0, 0.0])):
        env.reset(seed=3)
        outs.append(env.step(action)[0])
    for obs in outs[1:]:
        np.testing.assert_array_equal(obs, outs[0])


def test_a_frame_is_an_rgb_array_and_other_modes_are_refused():
    env = gymnasium.make("hfojax/SoccerScoreGoal-v0", render_mode="rgb_array")
    assert "rgb_array" in env.metadata["render_modes"]
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (500, 400, 3) and first.dtype == np.uint8
    terminated = truncated = False
    while not (terminated or truncated):  # a kick at air: the untouched limit ends it
        *_, terminated, truncated, _ = env.step(pad_action(2, [0.0, 0.0]))
    assert env.render().shape == first.shape
    with pytest.raises(ValueError, match="render_mode = 'ansi'"):
        SoccerEnv(render_mode="ansi")
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        gymnasium.make("hfojax/Soccer-v0").unwrapped.render()
    with pytest.raises(ValueError, match="vector env does not draw"):
        gymnasium.make_vec("hfojax/Soccer-v0", num_envs=2, render_mode="rgb_array")
