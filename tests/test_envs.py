"""The task suites on the real simulators (robosuite 1.5.2, Meta-World 3.1.1), kept small."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("robosuite")
pytest.importorskip("metaworld")

from sime import MultiAttemptWrapper  # noqa: E402
from sime.envs import MetaWorldEnv, RobomimicEnv, env_id, low_dim_keys, make_env  # noqa: E402
from sime.envs.demos import collect_demos, env_args_for, record_expert_episode, write_demos  # noqa: E402
from sime.envs.experts import MetaWorldWallExpert, make_expert  # noqa: E402
from sime.envs.robomimic import MODEL_SEED, TASKS  # noqa: E402
from sime.storage import read_env_args, read_hdf5  # noqa: E402

OBS_DIMS = {"Lift": 19, "Can": 23, "Square": 23, "Transport": 59, "ToolHang": 53}
HORIZONS = {"Lift": 400, "Can": 400, "Square": 400, "Transport": 700, "ToolHang": 700}


def flat(obs, keys):
    return np.concatenate([obs[k] for k in keys])


@pytest.mark.parametrize("task", list(OBS_DIMS))
def test_robomimic_ids_keys_and_shapes(task):
    env = gym.make(env_id(task))
    obs, info = env.reset(seed=0)
    keys = low_dim_keys(task)
    assert list(obs) == list(keys) and sum(obs[k].size for k in keys) == OBS_DIMS[task]
    assert env.spec.max_episode_steps == HORIZONS[task]
    assert env.action_space.shape == ((14,) if task == "Transport" else (7,))
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample() * 0)
    assert info["success"] is False and not terminated and reward == 0.0
    env.close()


def rollout(env, actions):
    return np.stack([flat(env.step(a)[0], env.obs_keys) for a in actions])


def test_robosuite_restore_is_exact_in_the_same_and_in_a_fresh_instance():
    env = RobomimicEnv("Lift", seed=0)
    first = flat(env.reset(seed=3)[0], env.obs_keys)
    state = env.get_state()
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, (50, 7))
    reference = rollout(env, actions)
    restored = flat(env.reset_to(state)[0], env.obs_keys)
    assert np.array_equal(restored, first)
    assert np.abs(rollout(env, actions) - reference).max() <= 1e-6
    fresh = RobomimicEnv("Lift", seed=99, model_seed=99)  # another cube: restoring rebuilds the model
    fresh.reset(seed=5)
    assert fresh.get_state()["model"] != state["model"]
    assert np.array_equal(flat(fresh.reset_to(state)[0], fresh.obs_keys), first)
    divergence = np.abs(rollout(fresh, actions) - reference).max()
    print(f"fresh-instance divergence over 50 steps: {divergence:.3g}")
    assert divergence <= 1e-6
    with pytest.raises(ValueError, match="'states'"):
        env.reset_to({"model": state["model"]})


@pytest.mark.parametrize("task", [t for t, spec in TASKS.items() if spec.drawn_on_build])
def test_robosuite_instances_reset_with_one_seed_start_alike(task):
    """Lift's cube and Transport's payload are drawn when the model is built: every instance
    must draw them alike, or a state's attempts on different workers start apart."""
    first, second = RobomimicEnv(task), RobomimicEnv(task)
    a, b = first.reset(seed=3)[0], second.reset(seed=3)[0]
    assert first.get_state()["model"] == second.get_state()["model"]
    assert all(np.array_equal(a[k], b[k]) for k in a)
    other = RobomimicEnv(task, model_seed=1)
    assert other.get_state()["model"] != first.get_state()["model"]
    for env in (first, second, other):
        env.close()


def test_robosuite_reset_seed_repeats_and_wrapper_restores():
    env = MultiAttemptWrapper(make_env("Can"), attempts=2)
    a, info_a = env.reset(seed=11)
    env.step(env.action_space.sample())
    b, info_b = env.reset()
    assert env.uses_state_api and info_b["attempt"] == 1
    assert all(np.array_equal(a[k], b[k]) for k in a)
    c, _ = env.reset()
    assert not np.array_equal(a["object"], c["object"])
    env.close()
    other = MultiAttemptWrapper(make_env("Can"), attempts=2)  # another worker, asked for attempt 1 only
    other.next_attempt = 1
    d, info_d = other.reset(seed=11)
    assert info_d["attempt"] == 1 and all(np.array_equal(a[k], d[k]) for k in a)
    other.close()


def test_gripper_hysteresis_holds_the_last_firm_command_through_weak_ones():
    moves = np.random.default_rng(1).uniform(-0.5, 0.5, (24, 7))
    wavering, firm = moves.copy(), moves.copy()
    wavering[:, 6] = np.tile([0.2, -0.8, 0.3, -0.1, 0.9, -0.3], 4)  # weak commands flip sign
    firm[:, 6] = [-1, -1, -1, -1, 1, 1] + [1, -1, -1, -1, 1, 1] * 3  # what a 0.5 hysteresis executes, starting open

    def play(env: RobomimicEnv, actions: np.ndarray) -> np.ndarray:
        env.reset_to(state)
        return rollout(env, actions)

    plain, held = RobomimicEnv("Lift", seed=0), RobomimicEnv("Lift", seed=0, gripper_hysteresis=0.5)
    plain.reset(seed=4)
    state = plain.get_state()
    assert np.array_equal(play(held, wavering), play(held, firm))  # firm commands pass through unchanged
    assert np.abs(play(plain, wavering) - play(plain, firm)).max() > 1e-3  # robosuite alone follows each sign
    assert held._gripper_dims.tolist() == [6]
    with pytest.raises(ValueError, match="gripper_hysteresis"):
        RobomimicEnv("Lift", gripper_hysteresis=1.5)


def test_metaworld_restore_is_bitwise_and_success_is_sticky():
    env = MetaWorldEnv("pick-place-v3", seed=0)
    first, _ = env.reset(seed=1)
    state = env.get_state()
    expert = make_expert("pick-place-v3")
    obs, success_steps = first, []
    for _ in range(150):
        obs, _, _, _, info = env.step(expert(obs))
        success_steps.append(info["success"])
    assert any(success_steps) and all(success_steps[success_steps.index(True) :])
    other = MetaWorldEnv("pick-place-v3", seed=7)
    other.reset()
    assert np.array_equal(other.reset_to(state)[0], first)
    assert np.array_equal(env.reset_to(state)[0], first)
    with pytest.raises(ValueError, match="rand_vec"):
        env.reset_to({"rand_vec": np.zeros(2)})
    wrapped = MultiAttemptWrapper(make_env("reach-wall-v3"), attempts=3)
    firsts = [wrapped.reset(seed=0 if i == 0 else None)[0] for i in range(4)]
    assert np.array_equal(firsts[0], firsts[2]) and not np.array_equal(firsts[0], firsts[3])


@pytest.mark.parametrize("task,states", [("Lift", 3), ("Can", 2), ("Square", 2), ("push-wall-v3", 3)])
def test_experts_solve_a_handful_of_states(task, states):
    demos = collect_demos(task, states, seed=1, progress=False, max_tries=states + 2)
    assert len(demos) == states and all(d.success for d in demos)
    assert len({len(d) for d in demos}) > 1 or states == 1  # different states, different lengths


STRATEGIES = (
    [("Lift", "left"), ("Lift", "right"), ("Can", "left"), ("Can", "right"), ("Square", "left"), ("Square", "right")]
    + [(task, strategy) for task in ("reach-wall-v3", "pick-place-wall-v3") for strategy in ("over", "left", "right")]
    + [("push-wall-v3", "left"), ("push-wall-v3", "right")]
)


@pytest.mark.parametrize("task,strategy", STRATEGIES)
def test_each_strategy_solves_the_task_on_its_own(task, strategy):
    env = make_env(task)
    expert = make_expert(task, strategy=strategy)
    states = 1 if task in ("Lift", "Can") else 3
    # Square's insertion misses at times (94 % left, 92 % right over 50 states,
    # benchmarks/results/strategies.json), and which states it misses moves with numba/scipy builds.
    required = 2 if task == "Square" else states
    outcomes = []
    for s in range(states):
        episode = record_expert_episode(env, expert, seed=20_000 + s, rng=np.random.default_rng(s))
        outcomes.append(episode.success)
        assert episode.metadata["strategy"] == strategy
        if task in MetaWorldWallExpert.STRATEGIES:
            assert MetaWorldWallExpert.route_taken(episode.observations["obs"][:, :3]) == strategy
    assert sum(outcomes) >= required, f"{task} {strategy}: successes {outcomes}, need {required}"
    env.close()


@pytest.mark.parametrize("task", ["Lift", "Can", "Square"])
def test_by_state_strategies_split_the_object_placement_range(task):
    # by_state demos take the side the object lies on: a middle off the placement range's
    # centre would give every demo the same strategy (Square's did, before it was measured)
    env, expert = make_env(task), make_expert(task)
    sides = []
    for s in range(16):
        env.reset(seed=s)
        sides.append(expert.side_coordinate(env.unwrapped) > 0)
    env.close()
    assert 0.2 <= np.mean(sides) <= 0.8, f"{task}: share of states on the left {np.mean(sides)}"


def test_strategies_take_different_paths_and_nuisance_is_off_by_default():
    env = make_env("reach-wall-v3")
    paths = {}
    for strategy in ("over", "left", "right"):
        runs = [
            record_expert_episode(env, make_expert("reach-wall-v3", strategy=strategy), 7, np.random.default_rng(i))
            for i in range(2)
        ]
        assert np.array_equal(runs[0].actions, runs[1].actions)  # without nuisance the rng changes nothing
        paths[strategy] = runs[0].observations["obs"][:, :3]
    assert paths["over"][:, 2].max() > 0.25 > paths["left"][:, 2].max()  # over the 0.12 m wall, or beside it
    assert paths["left"][:, 0].min() < -0.05 and paths["right"][:, 0].max() > 0.25  # past the wall's ends
    noisy = make_expert("reach-wall-v3", strategy="left", nuisance=True)
    a, b = (record_expert_episode(env, noisy, 7, np.random.default_rng(i)) for i in range(2))
    assert not np.array_equal(a.actions[: min(len(a), len(b))], b.actions[: min(len(a), len(b))])
    with pytest.raises(ValueError, match="strategies \\('over', 'left', 'right'\\), got 'under'"):
        make_expert("reach-wall-v3", strategy="under")


def test_demo_sets_take_strategies_in_turn_or_from_the_state():
    demos = collect_demos("pick-place-wall-v3", 6, seed=0, progress=False, strategies="in_turn")
    assert [d.metadata["strategy"] for d in demos] == ["over", "left", "right"] * 2
    demos = collect_demos("pick-place-wall-v3", 12, seed=0, progress=False)  # by_state, the default
    for demo in demos:
        x = demo.observations["obs"][0, 4]  # the puck's x decides, except within 5 mm of a boundary
        expected = "left" if x < -0.022 else "right" if x > 0.022 else "over" if abs(x) < 0.012 else demo.metadata["strategy"]
        assert demo.metadata["strategy"] == expected, (x, demo.metadata["strategy"])
        if abs(abs(x) - MetaWorldWallExpert.THIRD) > MetaWorldWallExpert.BAND:  # the state's own side, read back
            assert MetaWorldWallExpert.strategy_for("pick-place-wall-v3", demo.observations["obs"][0]) == expected
    assert len({d.metadata["strategy"] for d in demos}) > 1
    with pytest.raises(ValueError, match="'random'"):
        collect_demos("pick-place-wall-v3", 1, strategies="random")


def test_route_taken_reads_where_the_hand_crosses_the_wall():
    def path(x, z):  # straight from the start side (y = 0.6) to the far side (y = 0.9)
        return np.column_stack([np.full(7, x), np.linspace(0.6, 0.9, 7), np.full(7, z)])

    route = MetaWorldWallExpert.route_taken
    assert [route(path(-0.09, 0.05)), route(path(0.29, 0.05)), route(path(0.1, 0.3))] == ["left", "right", "over"]
    assert route(path(-0.03, 0.3)) == "over" and route(path(0.0, 0.08)) == "left"  # low inside the span: round an end
    assert route(path(0.1, 0.3)[:3]) == "none"
    with pytest.raises(ValueError, match=r"\(T, 3\), got \(7, 2\)"):
        route(path(0.1, 0.3)[:, :2])


def test_push_wall_demos_go_round_the_end_the_puck_lies_nearer_and_keep_it_low():
    demos = collect_demos("push-wall-v3", 6, seed=0, progress=False)
    for demo in demos:
        x = demo.observations["obs"][0, 4]
        expected = "left" if x < -0.005 else "right" if x > 0.005 else demo.metadata["strategy"]
        assert demo.metadata["strategy"] == expected, (x, demo.metadata["strategy"])
        if abs(x) > MetaWorldWallExpert.BAND:  # the state's own side, read back
            assert MetaWorldWallExpert.strategy_for("push-wall-v3", demo.observations["obs"][0]) == expected
        puck = demo.observations["obs"][:, 4:7]
        # past the wall's end it is on (x in [-0.02, 0.22]), and never lifted over its 0.12 m
        assert (puck[:, 0].min() < -0.06) if expected == "left" else (puck[:, 0].max() > 0.26)
        assert puck[:, 2].max() < 0.1 and demo.success
    assert len({d.metadata["strategy"] for d in demos}) == 2
    with pytest.raises(ValueError, match="strategies \\('left', 'right'\\), got 'over'"):
        make_expert("push-wall-v3", strategy="over")


def test_demo_file_round_trips_and_restores_its_states(tmp_path):
    path = write_demos("Lift", 2, tmp_path / "lift.hdf5", seed=0, progress=False)
    demos = read_hdf5(path)
    assert read_env_args(path)["env_name"] == "Lift"
    assert len(demos) == 2 and all(d.success and d.states is not None for d in demos)
    assert demos[0].obs_keys == list(low_dim_keys("Lift"))
    env = RobomimicEnv("Lift", seed=42)
    obs, _ = env.reset_to({"model": demos[1].metadata["model_file"], "states": demos[1].states[0]})
    assert np.array_equal(flat(obs, env.obs_keys), demos[1].obs_array(env.obs_keys)[0])
    replay = rollout(env, demos[1].actions[:20])
    assert np.abs(replay[:-1] - demos[1].obs_array(env.obs_keys)[1:20]).max() <= 1e-6


def test_unknown_tasks_are_named():
    with pytest.raises(ValueError, match="'Stack'"):
        RobomimicEnv("Stack")
    with pytest.raises(ValueError, match="'pick-v3'"):
        MetaWorldEnv("pick-v3")
    with pytest.raises(ValueError, match="no scripted expert for 'Transport'"):
        make_expert("Transport")


def test_cameras_render_the_right_way_up_and_restore_exactly():
    lift = MultiAttemptWrapper(gym.make("sime/Lift-v0", cameras=("agentview",), image_size=32), attempts=2)
    first, _ = lift.reset(seed=3)
    image = first["agentview_image"]
    assert image.shape == (32, 32, 3) and image.dtype == np.uint8
    assert lift.observation_space["agentview_image"].dtype == np.uint8
    assert image[-8:].mean() > image[:8].mean() + 40  # the bright table fills the bottom, the robot the top
    lift.step(lift.action_space.sample())
    again, info = lift.reset()  # the wrapper compares every key, images included, bit for bit
    assert info["attempt"] == 1 and np.array_equal(again["agentview_image"], image)
    lift.close()
    wall = MultiAttemptWrapper(make_env("pick-place-wall-v3", cameras=("corner", "gripperPOV"), image_size=32), attempts=2)
    first, _ = wall.reset(seed=3)
    assert set(first) == {"obs", "corner_image", "gripperPOV_image"} and first["obs"].shape == (39,)
    wall.step(np.zeros(4, np.float32))
    again, _ = wall.reset()
    assert all(np.array_equal(first[k], again[k]) for k in first)
    wall.close()
    with pytest.raises(ValueError, match="unknown Meta-World cameras"):
        make_env("reach-v3", cameras=("agentview",))


@pytest.mark.parametrize("model_seed", [MODEL_SEED, 3, None])
def test_env_args_record_the_model_seed_the_env_was_built_with(model_seed):
    env = RobomimicEnv("Lift", model_seed=model_seed)
    assert env_args_for("Lift", model_seed=model_seed)["env_kwargs"]["seed"] == env.env_kwargs["seed"]
    env.close()


def test_image_demos_are_stored_compressed_per_frame_and_read_back(tmp_path):
    import h5py

    path = write_demos("Lift", 1, tmp_path / "lift_images.hdf5", seed=1, progress=False, cameras=("agentview",), image_size=32)
    with h5py.File(path) as f:
        images = f["data/demo_0/obs/agentview_image"]
        assert images.dtype == np.uint8 and images.compression == "gzip" and images.chunks == (1, 32, 32, 3)
        assert read_env_args(path)["env_kwargs"]["camera_names"] == ["agentview"]
    (demo,) = read_hdf5(path)
    assert demo.success and demo.observations["agentview_image"].shape == (len(demo), 32, 32, 3)
    env = RobomimicEnv("Lift", cameras=("agentview",), image_size=32)
    assert read_env_args(path)["env_kwargs"]["seed"] == env.env_kwargs["seed"]  # a replay builds this cube
    restored, _ = env.reset_to({"states": demo.states[0], "model": demo.metadata["model_file"]})
    assert np.array_equal(restored["agentview_image"], demo.observations["agentview_image"][0])
    env.close()
